"""The ``liaison`` command line, through the installed entry point."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import small_scenario

LIAISON = str(Path(sys.executable).parent / "liaison")


def cli(*args, check=True, timeout=300):
    proc = subprocess.run([LIAISON, *args], capture_output=True, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"liaison {' '.join(args)} failed ({proc.returncode}):\n{proc.stderr}")
    return proc


def test_entry_point_is_installed():
    assert Path(LIAISON).exists()


@pytest.mark.parametrize("command", [[], ["run"], ["presets"], ["estimate"], ["simulate"], ["crlb"], ["bench"], ["serve"], ["worker"]])
def test_help_everywhere(command):
    out = cli(*command, "--help").stdout
    assert "usage: liaison" in out


def test_presets_list_and_one_as_json():
    out = cli("presets").stdout
    header = out.splitlines()[0].split()
    assert header[:3] == ["preset", "body", "estimates"] and "hypotheses" in header
    for name in ("ceres-j2", "vesta-j2", "vesta-j2j3", "vesta-mismatch"):
        assert any(line.startswith(name + " ") for line in out.splitlines())
    listed = json.loads(cli("presets", "--json").stdout)
    assert [p["name"] for p in listed] == ["ceres-j2", "vesta-j2", "vesta-j2j3", "vesta-mismatch", "vesta-c22"]
    assert listed[2]["hypotheses"] == listed[3]["hypotheses"] == 400
    preset = json.loads(cli("presets", "vesta-j2j3").stdout)
    assert preset["mmae"]["grids"]["J3"]["count"] == 20


def test_preset_files_have_no_float_noise():
    from liaison.catalog import get_preset

    text = cli("presets", "vesta-j2").stdout
    assert not re.search(r"\d\.\d*(0000000|9999999)\d", text), text
    printed = json.loads(text)
    assert printed["initial_covariance"]["position_variance"] == 0.12
    exact = get_preset("vesta-j2").model_dump(mode="json")
    assert printed["initial_covariance"]["velocity_variance"] == pytest.approx(
        exact["initial_covariance"]["velocity_variance"], rel=1e-14)


@pytest.mark.parametrize("command", ["run", "presets", "estimate", "simulate", "crlb", "bench", "serve", "worker"])
def test_help_names_only_options_that_exist(command):
    from liaison.cli import _parser

    sub = next(a for a in _parser()._actions if a.dest == "==SUPPRESS==" or hasattr(a, "choices") and a.choices
               and command in a.choices).choices[command]
    options = {o for a in sub._actions for o in a.option_strings}
    text = (sub.description or "") + " ".join(a.help or "" for a in sub._actions)
    named = set(re.findall(r"(?<![\w-])--[a-z][a-z-]*", text))
    assert named <= options, named - options
    assert "INDEX" not in sub.format_help()
    undocumented = [a.option_strings for a in sub._actions if a.option_strings and not a.help]
    assert not undocumented

def test_run_the_mismatch_preset(tmp_path):
    """vesta-mismatch runs by name: a rotating C22/S22 truth, the zonal filter estimating J2 and J3."""
    out = tmp_path / "mismatch.json"
    proc = cli("run", "vesta-mismatch", "--trials", "2", "--seed", "1", "--out", str(out))
    assert "J2" in proc.stdout and "J3" in proc.stdout
    res = json.loads(out.read_text())
    assert res["scenario"]["name"] == "vesta-mismatch"
    assert res["scenario"]["truth"]["coefficients"] == ["J2", "J3", "C22", "S22"]
    assert res["scenario"]["body"]["C22"] == 3.0e-3 and res["scenario"]["body"]["omega"] > 0
    assert res["summary"]["n_trials"] == 2 and res["summary"]["J_true"] == [0.031779, -3.31055e-3]
    assert [t["J_names"] for t in res["trials"]] == [["J2", "J3"]] * 2


def test_run_an_edited_preset_file(tmp_path):
    preset = json.loads(cli("presets", "vesta-j2").stdout)
    preset["steps"] = 15
    preset["mmae"]["grids"]["J2"]["count"] = 20
    scen = tmp_path / "scenario.json"
    scen.write_text(json.dumps(preset))
    out = tmp_path / "result.json"
    proc = cli("run", str(scen), "--trials", "2", "--seed", "3", "--workers", "2", "--out", str(out))
    assert "converged       " in proc.stdout and "J2" in proc.stdout and "refinements" in proc.stdout
    assert "2/2 trials" in proc.stderr  # progress bar
    r = json.loads(out.read_text())
    assert r["seed"] == 3 and len(r["trials"]) == 2
    assert set(r["summary"]) >= {"convergence_rate", "J_true", "J_final_mean"}
    assert all({"J_final", "converged", "refine_steps"} <= set(t) for t in r["trials"])


def test_simulate_then_estimate_from_csv(tmp_path):
    s = small_scenario(steps=15)
    scen = tmp_path / "s.json"
    scen.write_text(s.model_dump_json())
    csv = tmp_path / "meas.csv"
    cli("simulate", str(scen), "--trial", "1", "--out", str(csv))
    assert csv.read_text().splitlines()[0] == "t,range,range_rate"
    out = tmp_path / "est.json"
    truth = tmp_path / "meas.truth.json"
    proc = cli("estimate", str(scen), "--measurements", str(csv), "--initial", str(truth), "--out", str(out))
    table = proc.stdout
    assert "coefficient" in table and "1 sigma" in table and "error / sigma" in table and " m " not in table
    row = next(line.split() for line in table.splitlines() if line.startswith("J2 "))
    est = json.loads(out.read_text())
    assert len(est["t"]) == 16 and len(est["J"]) == 16
    assert float(row[1]) == pytest.approx(est["J_final"][0], rel=1e-6)  # the pipeline's answer (the smoother's)
    assert float(row[3]) == pytest.approx(json.loads(truth.read_text())["J_true"]["J2"], rel=1e-6)
    assert "position error (norm)" in table and "km/s" in table
    report = json.loads(cli("estimate", str(scen), "--measurements", str(csv), "--initial", str(truth), "--json").stdout)
    (c,) = report["coefficients"]
    assert report["sigma_kind"] == "1 sigma" and c["error"] == pytest.approx(c["estimate"] - c["true"])
    assert c["error_over_sigma"] == pytest.approx(c["error"] / c["sigma"])


@pytest.mark.parametrize("args, fragment", [
    (["run", "no-such-preset"], "neither a preset"),
    (["presets", "pluto"], "unknown preset"),
    (["run", "vesta-j2j3", "--trials", "100", "--budget", "1000"], "exceeds the budget"),
    (["run", "vesta-j2", "--trials", "0"], "trials"),
    (["run", "vesta-j2", "--workers", "0"], "--workers"),
    (["run", "vesta-j2", "--trials", "1", "--out", "/no/such/folder/r.json"], "does not exist"),
    (["run", "vesta-j2", "--trials", "1", "--out", "r.txt"], "must end in .json"),
    (["bench", "--trials", "0"], "--trials"),
    (["crlb", "vesta-j2", "--samples", "0"], "--samples"),
    (["simulate", "vesta-j2", "--trial", "-1", "--out", "/tmp/x.csv"], "--trial"),
    (["serve", "--workers", "-1"], "--workers"),
    (["serve", "--port", "70000"], "--port"),
])
def test_bad_input_is_a_message_not_a_traceback(args, fragment):
    proc = cli(*args, check=False)
    assert proc.returncode == 2
    assert fragment in proc.stderr and "Traceback" not in proc.stderr


def test_bad_scenario_file_names_the_field(tmp_path):
    preset = json.loads(cli("presets", "vesta-j2").stdout)
    preset["orbits"][0]["e"] = 1.5
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(preset))
    proc = cli("run", str(f), check=False)
    assert proc.returncode == 2 and "orbits.0.e" in proc.stderr and "Traceback" not in proc.stderr
    f.write_text("{not json")
    proc = cli("run", str(f), check=False)
    assert proc.returncode == 2 and "not valid JSON" in proc.stderr


def test_estimate_with_bad_csv(tmp_path):
    csv = tmp_path / "m.csv"
    csv.write_text("t,range,range_rate\n1,2,abc\n")
    s = small_scenario()
    scen = tmp_path / "s.json"
    scen.write_text(s.model_dump_json())
    proc = cli("estimate", str(scen), "--measurements", str(csv), check=False)
    assert proc.returncode == 2 and "line 2" in proc.stderr
    csv.write_text("t,range,range_rate\n1,2,3\n")
    init = tmp_path / "init.json"
    init.write_text(json.dumps({"x0": [1, 2, 3]}))
    proc = cli("estimate", str(scen), "--measurements", str(csv), "--initial", str(init), check=False)
    assert proc.returncode == 2 and "x0: expected shape (12,)" in proc.stderr and "Traceback" not in proc.stderr


def test_crlb_table_and_json():
    out = json.loads(cli("crlb", "vesta-j2", "--samples", "2", "--json").stdout)
    assert out["J_names"] == ["J2"] and 0 < out["sigma_J_rel_percent_median"][0] < 0.1
    text = cli("crlb", "vesta-j2", "--samples", "2").stdout
    assert "1 sigma" in text and "{" not in text
    row = next(line.split() for line in text.splitlines() if line.startswith("J2 "))
    assert float(row[2]) == pytest.approx(out["sigma_J_median"][0], rel=1e-2)


def test_bench_json_and_table():
    from liaison.cli import bench_table

    out = json.loads(cli("bench", "--trials", "1", "--json").stdout)
    assert out["preset"] == "vesta-j2" and out["hypotheses"] == 200 and out["steps"] == 100
    assert out["hypothesis_steps_per_second"] > 0 and out["seconds_per_trial"] > 0 and out["peak_memory_mb"] > 0
    assert out["rkn8_max_step_error_km"] < out["rk4x10_max_step_error_km"] < 1e-3 * out["range_sigma_km"]
    assert out["pipeline_over_previous_time"] == pytest.approx(
        out["pipeline_seconds_per_trial"] / out["previous_pipeline_seconds_per_trial"])
    assert out["rotating_over_zonal_propagation_cost"] == pytest.approx(
        out["propagation_zonal_hypothesis_steps_per_second"] / out["propagation_rotating_hypothesis_steps_per_second"])
    stages = out["stage_seconds_per_trial"]
    assert {"bank", "hand-over start", "augmented filter", "Gaussian sum", "pass checks", "smoother", "bound",
            "simulation", "other"} <= set(stages) and all(v >= 0 for v in stages.values())
    assert stages["bank"] > 0 and stages["augmented filter"] > 0 and stages["smoother"] > 0
    assert sum(stages.values()) == pytest.approx(out["staged_seconds_per_trial"], rel=1e-6)
    text = bench_table(out)
    assert "seconds per trial by stage" in text
    text = text.split("\nseconds per trial by stage")[0]
    rows = {line[:34].strip(): line[34:].split() for line in text.splitlines()[3:]}
    assert rows["time per trial (median)"][1] == "s" and rows["throughput"][1] == "hypothesis-steps/s"
    assert float(rows["time per trial (median)"][0]) == pytest.approx(out["seconds_per_trial"], rel=1e-2)
    assert "bank propagation, rotating C22/S22" in text
    assert "{" not in text


def test_bench_measures_the_rotating_truth_against_dop853():
    """bench's accuracy row follows the truth's field: for vesta-mismatch, the turning C22/S22."""
    from liaison.bench import bench_rotation, propagation_accuracy
    from liaison.catalog import get_preset

    acc = propagation_accuracy(get_preset("vesta-mismatch"), steps=10)
    assert acc["rkn8_max_step_error_km"] < 1e-9 and "rk4x10_max_step_error_km" not in acc
    cost = bench_rotation(small_scenario("vesta-mismatch", steps=4, count=4), steps=2, repeats=1)
    assert cost["propagation_zonal_hypothesis_steps_per_second"] > 0
    assert cost["propagation_rotating_hypothesis_steps_per_second"] > 0
    s = small_scenario("vesta-mismatch", steps=4, count=4)
    per_hypothesis_step = 38 * 12 * s.propagator_substeps  # sigma states x stages x substeps
    assert cost["propagation_zonal_ns_per_point_stage"] * per_hypothesis_step == pytest.approx(
        1e9 / cost["propagation_zonal_hypothesis_steps_per_second"])


def test_run_summary_labels_outlier_trials_and_uses_km(tmp_path):
    s = small_scenario(steps=12, count=12, trials=4)
    d = s.model_dump(mode="json")
    d["estimator"]["handover"] = "none"
    d["mmae"]["grids"]["J2"].update(min=0.05, max=0.08)  # the truth (0.0318) is off the grid: every trial fails
    f = tmp_path / "off-grid.json"
    f.write_text(json.dumps(d))
    out = cli("run", str(f), "--quiet").stdout
    assert "outliers        4  (trial indices: 0, 1, 2, 3)" in out
    assert "trial 2: nees: " in out and "crlb5: J2 off by" in out
    crlb5 = next(line for line in out.splitlines() if line.startswith("crlb5 "))
    assert crlb5.split()[1:3] == ["0.0", "%"] and crlb5.endswith("0, 1, 2, 3")
    assert " km" in out and " km/s" in out and " m " not in out and "mm/s" not in out
    stats = {line.split()[0]: line.split() for line in out.splitlines() if line.startswith(("all ", "converged "))}
    assert stats["all"][1] == "4" and stats["converged"][1:3] == ["0", "-"]


def test_run_summary_shows_protocol_criteria_and_efficiency():
    """The contract of issue 7 (summary.criteria, summary.efficiency) as the run table shows it."""
    from liaison.cli import summary_table

    summary = {"n_trials": 10, "n_converged": 9, "convergence_rate": 0.9, "outliers": [7], "outlier_reasons": {"7": "x"},
               "J_names": ["J2"], "J_true": [0.03], "J_final_mean": [0.03], "J_final_std": [1e-5],
               "J_rel_error_final_mean": [1e-4], "crlb_sigma_J": [1e-5], "J_rmse_over_crlb": [1.2],
               "pos_rmse_final_km": [0.1, 0.2], "vel_rmse_final_km_s": [1e-4, 2e-4], "refinements_mean": 4.0,
               "nees_mean": 12.0, "nis_mean": 2.0, "repairs_total": 0,
               "criteria": {"nees": {"rate": 0.8, "ci_low": 0.49, "ci_high": 0.94, "outliers": [3, 7]},
                            "crlb5": {"rate": 1.0, "ci_low": 0.72, "ci_high": 1.0, "outliers": []}},
               "efficiency": {"J2": {"all": 1.31, "converged": 1.2, "without_catastrophic": 1.1, "catastrophic": 1}},
               "statistics": {"all": {"n": 10, "pos_rmse_final_km": [0.1, 0.2], "vel_rmse_final_km_s": [1e-4, 2e-4],
                                      "anees": 12.5, "anis": 2.01}, "crlb5": None}}
    text = summary_table({"scenario": {"name": "x"}, "seed": 0, "summary": summary, "metrics": {}})
    lines = text.splitlines()
    assert next(line for line in lines if line.startswith("nees ")).split() == ["nees", "80.0", "%", "49.0-94.0", "%", "3,", "7"]
    assert next(line for line in lines if line.startswith("crlb5 ")).split()[-1] == "none"
    assert next(line for line in lines if line.startswith("J2 ") and "1.31" in line).split() == ["J2", "1.31", "1.20", "1.10", "1"]
    assert next(line for line in lines if line.startswith("all ")).split() == [
        "all", "10", "1.000e-01", "2.000e-01", "1.000e-04", "2.000e-04", "12.5", "2.01"]
    assert any(line.split()[:3] == ["crlb5", "0", "-"] for line in lines)  # an empty set


def test_bench_reference_without_filterpy_is_a_message():
    code = ("import sys; sys.modules['filterpy'] = None  # as in the lean install\n"
            "from liaison.cli import main; sys.exit(main(['bench', '--reference', '--trials', '1']))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "pip install filterpy" in proc.stderr and "Traceback" not in proc.stderr
