"""scripts/bias_study.py (issue 29 item 3): its cells are what they say, the degree-2 model is
unbiased about a degree-2 truth, and the summary's altitudes are read off as documented. The
generated table in docs/data is the script's output (its header and the sets)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def bias():
    spec = importlib.util.spec_from_file_location("bias_study_under_test", ROOT / "scripts" / "bias_study.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_cells_scenario_is_vesta20h_about_its_own_body(bias):
    s = bias.scenario("J2+J3", 8, 1000.0, 200, 4.0)
    assert s.truth.field.degree == 8 and s.truth.field.coefficients == "VESTA20H"
    assert s.body.radius == 265.0 and s.body.J2 == pytest.approx(math.sqrt(5) * 0.03177939699038)
    assert s.orbits[0].a * (1 - s.orbits[0].e) == pytest.approx(1265.0)
    assert s.estimated == ["J2", "J3"] and s.dt / s.propagator_substeps <= bias.MAX_SUBSTEP_S
    assert bias.scenario("J2+C22+S22", 2, 1000.0, 200, 4.0).estimated == ["J2", "C22", "S22"]


def test_the_degree_2_model_is_unbiased_about_a_degree_2_truth(bias):
    r = bias.cell("J2+C22+S22", 2, 500.0, np.array([10.0, 200.0]), 40, 1.0)
    assert r["converged"] and np.all(np.abs(r["bias_over_sigma"]) < 0.05)


def test_the_summary_reads_the_altitude_below_which_the_bias_exceeds_sigma(bias):
    rows = [{"altitude_km": h, "names": ["J2"], "bias_over_sigma": [q], "converged": ok}
            for h, q, ok in ((100.0, 0.0, False), (200.0, 4.0, True), (400.0, 0.5, True), (800.0, 0.1, True))]
    e = bias.crossing(rows)["J2"]
    assert e["below_km"] == 200.0 and e["median_abs_bias_over_sigma"]["100.0"] is None
    assert e["crossing_km"] == pytest.approx(200.0 * 2 ** (math.log(4.0) / math.log(8.0)))


def test_the_generated_table_is_there():
    data = json.loads((ROOT / "docs" / "data" / "bias_study.json").read_text())
    assert data["generated_by"] == "scripts/bias_study.py"
    assert {s["set"] for s in data["summary"]} == {"J2", "J2+J3", "J2+C22+S22", "J2+J3+C22+S22"}
    csv = (ROOT / "docs" / "data" / "bias_study.csv").read_text().splitlines()
    assert csv[0].startswith("set,degree,coefficient,") and csv[0].endswith(",below_km,crossing_km")


def test_the_monte_carlo_cells_hold_every_trial_and_their_summaries_follow_from_them():
    """docs/data/bias_mc_s51.json (decisions row 26): 6 cells of 20 trials, both estimators per
    trial; each cell's mean, standard error and t against J* recomputed from the stored answers."""
    cells = json.loads((ROOT / "docs" / "data" / "bias_mc_s51.json").read_text())["cells"]
    assert [(c["degree"], c["altitude_km"]) for c in cells] == [(N, h) for N in (3, 8) for h in (2000.0, 3000.0, 4000.0)]
    for c in cells:
        F, G = np.array(c["J_final"]), np.array(c["ground_fit"]["J"])
        assert c["seed"] == 51 and F.shape == G.shape == (20, 2) and len(c["ground_fit"]["accepted"]) == 20
        for answers, mean, t in ((F, c["mc_mean"], c["mean_minus_J_star_over_sem"]),
                                 (G, c["ground_fit"]["mean"], c["ground_fit"]["t_vs_J_star"])):
            sem = answers.std(axis=0, ddof=1) / math.sqrt(20)
            np.testing.assert_allclose(mean, answers.mean(axis=0), rtol=1e-12)
            np.testing.assert_allclose(t, (answers.mean(axis=0) - np.array(c["J_star"])) / sem, rtol=1e-9)
        accepted = np.array(c["ground_fit"]["accepted"])
        np.testing.assert_array_equal(F[accepted], G[accepted])  # an accepted fit is the pipeline's answer


def test_the_report_judges_the_cells_by_the_rule_fixed_before_the_run():
    import sys
    sys.path.insert(0, str(ROOT / "scripts"))
    import report

    cells = json.loads((ROOT / "docs" / "data" / "bias_mc_s51.json").read_text())["cells"]
    lines, worst = report.bias_mc_lines(cells)
    assert len(lines) == 2 + 12 and worst["ground fit"][1] == pytest.approx(3.255, abs=1e-3)  # t_{1-0.025/12, 19}
    moved = [dict(c, mean_minus_J_star_over_sem=[0.0, 9.0]) if i == 0 else c for i, c in enumerate(cells)]
    assert report.bias_mc_lines(moved)[1]["pipeline"][0] == 9.0  # the verdict follows the data
