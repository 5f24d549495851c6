"""The ``liaison`` command line, through the installed entry point."""

import json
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
    for name in ("ceres-j2", "vesta-j2", "vesta-j2j3"):
        assert name in out
    preset = json.loads(cli("presets", "vesta-j2j3").stdout)
    assert preset["mmae"]["grids"]["J3"]["count"] == 20


def test_run_an_edited_preset_file(tmp_path):
    preset = json.loads(cli("presets", "vesta-j2").stdout)
    preset["steps"] = 15
    preset["mmae"]["grids"]["J2"]["count"] = 20
    scen = tmp_path / "scenario.json"
    scen.write_text(json.dumps(preset))
    out = tmp_path / "result.json"
    proc = cli("run", str(scen), "--trials", "2", "--seed", "3", "--workers", "2", "--out", str(out))
    assert "convergence rate" in proc.stdout and "J2" in proc.stdout and "refinements" in proc.stdout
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
    proc = cli("estimate", str(scen), "--measurements", str(csv), "--initial", str(tmp_path / "meas.truth.json"), "--out", str(out))
    assert "J2:" in proc.stdout
    est = json.loads(out.read_text())
    assert len(est["t"]) == 16 and len(est["J"]) == 16


@pytest.mark.parametrize("args, fragment", [
    (["run", "no-such-preset"], "neither a preset"),
    (["presets", "pluto"], "unknown preset"),
    (["run", "vesta-j2j3", "--trials", "100", "--budget", "1000"], "exceeds the budget"),
    (["run", "vesta-j2", "--trials", "0"], "trials"),
    (["run", "vesta-j2", "--workers", "0"], "--workers"),
    (["run", "vesta-j2", "--trials", "1", "--out", "/no/such/folder/r.json"], "does not exist"),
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


def test_crlb_json():
    out = json.loads(cli("crlb", "vesta-j2", "--samples", "2", "--json").stdout)
    assert out["J_names"] == ["J2"] and 0 < out["sigma_J_rel_percent_median"][0] < 0.1


def test_bench_prints_one_json_object():
    out = json.loads(cli("bench", "--trials", "1").stdout)
    assert out["preset"] == "vesta-j2" and out["hypotheses"] == 200 and out["steps"] == 100
    assert out["hypothesis_steps_per_second"] > 0 and out["seconds_per_trial"] > 0 and out["peak_memory_mb"] > 0
    assert out["rkn8_max_step_error_km"] < out["rk4x10_max_step_error_km"] < 1e-3 * out["range_sigma_km"]
