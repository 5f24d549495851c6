"""The repair (issue 25, item 2; ``estimator.repair`` "wider-fit", liaison/estimator/repair.py).

Exact tier: the setting and ``truth.initial_error_scale`` are validated naming their field; a
scenario without them dumps and simulates as before. Statistical tier: on a small case the
repair finds the minimum the data support from a start far from it, where the smoother's own
start does not (the meta-check: without the repair's starts the same search fails). The
carrying: the record goes through the trial's arrays, its summary, the campaign summary, the
Dataset and the CLI's summary lines; a trial the self-check calls ok is not touched.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from pydantic import ValidationError

from conftest import small_scenario
from liaison import selfcheck, smoother
from liaison.estimator import FilterConfig
from liaison.estimator import repair
from liaison.estimator.results import Series
from liaison.montecarlo import TrialResult, run_trial
from liaison.scenario import Scenario
from liaison.simulate import simulate, trial_rng


def _with(s: Scenario, estimator=None, truth=None) -> Scenario:
    d = s.model_dump(mode="json")
    d["estimator"].update(estimator or {})
    d["truth"].update(truth or {})
    return Scenario.model_validate(d)


# --- the settings ----------------------------------------------------------------------------

BAD = [
    ({"estimator": {"repair": "harder"}}, "estimator.repair", "Input should be 'off' or 'wider-fit'"),
    ({"estimator": {"repair": "wider-fit", "smoother": False}}, "estimator.repair", "smoother's chi-square test"),
    ({"estimator": {"repair": "wider-fit", "smoother_test_alpha": 0.0}}, "estimator.repair", "smoother_test_alpha > 0"),
    ({"truth": {"initial_error_scale": 0.0}}, "truth.initial_error_scale", "greater than 0"),
    ({"truth": {"initial_error_scale": -2.0}}, "truth.initial_error_scale", "greater than 0"),
    ({"truth": {"initial_error_scale": 1e4}}, "truth.initial_error_scale", "less than or equal"),
]


@pytest.mark.parametrize(("change", "field", "words"), BAD, ids=[f"{b[1]}-{i}" for i, b in enumerate(BAD)])
def test_a_bad_setting_is_refused_naming_the_field(change, field, words):
    s = small_scenario(steps=10, count=12)
    with pytest.raises(ValidationError) as info:
        _with(s, **change)
    errors = info.value.errors()
    assert [".".join(map(str, e["loc"])) for e in errors] == [field], errors
    assert words in errors[0]["msg"], errors[0]["msg"]


def test_without_the_new_fields_the_scenario_dumps_and_simulates_as_before():
    s = small_scenario(steps=12, count=12)
    d = s.model_dump(mode="json")
    assert "initial_error_scale" not in d["truth"] and "repair" not in d["estimator"]  # dumps, and hashes, as before
    assert Scenario.model_validate(d).estimator.repair == "off" and FilterConfig.from_scenario(s).repair == "off"
    chosen = _with(s, estimator={"repair": "wider-fit"}).model_dump(mode="json")
    assert chosen["estimator"]["repair"] == "wider-fit"  # a repair that is asked for is kept
    assert Scenario.model_validate(chosen).estimator.repair == "wider-fit"
    one = _with(s, truth={"initial_error_scale": 1.0})
    ref, same = simulate(s, trial_rng(41, 2)), simulate(one, trial_rng(41, 2))
    for name in ("x_true", "z", "x0_est", "P0"):
        np.testing.assert_array_equal(getattr(same, name), getattr(ref, name), err_msg=name)
    wide = simulate(_with(s, truth={"initial_error_scale": 3.0}), trial_rng(41, 2))
    np.testing.assert_array_equal(wide.x_true, ref.x_true)  # the truth is the same; only the estimate moves
    np.testing.assert_allclose(wide.x0_est - wide.x_true[0], 3.0 * (ref.x0_est - ref.x_true[0]), rtol=1e-9, atol=1e-12)


# --- the search --------------------------------------------------------------------------------

def _small_case():
    s = small_scenario("vesta-j2", steps=60, count=12)
    sim = simulate(s, trial_rng(41, 0))
    config = FilterConfig.from_scenario(_with(s, estimator={"repair": "wider-fit"}))
    series = Series(sim.t[1:], sim.z, sim.x0_est, sim.P0, 0.0)
    return s, sim, config, series


def _bad_smoother_fit(sim, config, series):
    """The smoother's own kind of start gone wrong: a final state 0.5 km off, propagated back
    over the whole pass and fitted (its chi-square is far beyond the limit)."""
    dts, common = repair._fit_args(series, config)
    J = np.array([config.fixed.get("J2", 0.0) or 0.031779])
    x_K = sim.x_true[-1].copy()
    x_K[0:3] += 0.5
    x_K[6:9] -= 0.5
    x0 = smoother.back_propagate(x_K, J, config.names, config.fixed, dts, config.mu, config.radius, config.substeps)
    fit = smoother.smooth(series.z, dts, series.x0, series.P0, x0, J, **common)
    limit = smoother.chi2_limit(series.K, 1, config.smoother_alpha)
    return smoother.PassFit(fit, False, limit, 2), dts, common


def test_the_repair_finds_the_supported_minimum_from_a_bad_start():
    s, sim, config, series = _small_case()
    smoothed, dts, common = _bad_smoother_fit(sim, config, series)
    assert smoothed.fit.cost > 100 * smoothed.limit  # the smoother's start really is bad
    x_k = sim.x_true[10].copy()
    x_k[0:3] += 0.3  # a surviving hypothesis at a hand-over at step 10: 0.3 km off, its J 5 % off
    J_true = s.true_coefficients()["J2"]
    banked = SimpleNamespace(request=SimpleNamespace(w=np.array([0.9, 1e-5]), x=np.array([x_k, x_k + 50.0]),
                                                     J_bank=np.array([[1.05 * J_true], [0.5 * J_true]]), k=10))
    found = repair.run(series, config, banked, None, smoothed, None, "fit-rejected")
    assert found.adopted and found.outcome == "repaired" and found.verdict == "ok"
    assert found.best.label == "hypothesis 0"
    assert [c.label for c in found.candidates][:1] == ["hypothesis 0"]  # the light hypothesis is not started from
    assert found.best.fit.cost <= found.limit and found.residual_ratio <= 1.0
    z = (found.best.fit.J[0] - J_true) / found.best.fit.sigma_J[0]
    assert abs(z) < 3.0, z
    record = found.to_json()
    assert record["repaired_by"] == "hypothesis 0" and record["passing"] >= 1 and record["chi2"] <= record["chi2_limit"]

    # the meta-check: the same re-check over the smoother's own fit alone (no wider search) fails
    alone = repair.judge((repair.Candidate("smoother", smoothed.fit),), smoothed.limit, "fit-rejected", series, config,
                         dts, common)
    assert not alone.adopted and alone.outcome == "no-passing-fit" and alone.verdict == "fit-rejected"


def test_two_passing_minima_that_disagree_are_not_adopted():
    s, sim, config, series = _small_case()
    dts, common = repair._fit_args(series, config)
    J = np.array([s.true_coefficients()["J2"]])
    good = smoother.smooth(series.z, dts, series.x0, series.P0, sim.x_true[0], J, **common)
    limit = smoother.chi2_limit(series.K, 1, config.smoother_alpha)
    other = smoother.SmootherResult(good.x0, good.J + 10 * good.sigma_J, good.cov, good.sigma_J, good.cost + 1.0,
                                    good.iterations, True)
    found = repair.judge((repair.Candidate("a", good), repair.Candidate("b", other)), limit, "diverged", series, config,
                         dts, common)
    assert found.outcome == "ambiguous" and not found.adopted and found.verdict == "diverged"
    close = smoother.SmootherResult(good.x0, good.J + 0.5 * good.sigma_J, good.cov, good.sigma_J, good.cost + 1.0,
                                    good.iterations, True)
    assert repair.judge((repair.Candidate("a", good), repair.Candidate("b", close)), limit, "diverged", series, config,
                        dts, common).adopted


def test_the_least_determined_directions_are_the_covariances_widest():
    cov = np.diag([1.0] * 12 + [4.0])
    cov[0, 12] = cov[12, 0] = 1.9  # x0[0] and J strongly correlated: their joint direction is the widest
    fit = smoother.SmootherResult(np.zeros(12), np.zeros(1), cov, np.array([2.0]), 0.0, 1, True)
    starts = repair.direction_starts(fit, count=1, step=3.0)
    assert [label for label, _, _ in starts] == ["direction 1+", "direction 1-"]
    (_, x_plus, J_plus), (_, x_minus, J_minus) = starts
    np.testing.assert_allclose(x_plus, -x_minus)
    assert abs(x_plus[0]) > 0 and abs(J_plus[0]) > 0 and np.allclose(x_plus[1:], 0.0)
    assert repair.direction_starts(None) == [] and repair.direction_starts(
        smoother.SmootherResult(np.zeros(12), np.zeros(1), np.full((13, 13), np.nan), np.array([np.nan]), 0, 1, False)) == []


# --- through the pipeline and the results ----------------------------------------------------------

def test_an_ok_trial_is_not_touched_and_the_record_is_carried(tmp_path):
    s = small_scenario("vesta-j2", steps=40, count=12)
    off = run_trial(s, 0, seed=41)
    on = run_trial(_with(s, estimator={"repair": "wider-fit"}), 0, seed=41)
    assert off.checked.ok and on.checked.ok and off.repair is None
    assert on.repair == {"setting": "wider-fit", "tried": False}
    np.testing.assert_array_equal(on.J_final, off.J_final)
    np.testing.assert_array_equal(on.sigma_J_final, off.sigma_J_final)
    assert "repair" not in off.summary() and on.summary()["repair"] == on.repair
    np.savez(tmp_path / "t.npz", **on.to_arrays())
    back = TrialResult.from_arrays(np.load(tmp_path / "t.npz"))
    assert back.repair == on.repair
    np.savez(tmp_path / "o.npz", **off.to_arrays())
    assert TrialResult.from_arrays(np.load(tmp_path / "o.npz")).repair is None

    from dataclasses import replace

    from liaison.dataset import campaign_dataset

    repaired = replace(on, index=1, repair={"setting": "wider-fit", "tried": True, "outcome": "repaired",
                                            "adopted": True, "repaired_by": "component 1"})
    ds = campaign_dataset([on, repaired], s)
    assert list(ds["repair"].values) == ["not tried", "repaired"]
    assert list(ds["repaired_by"].values) == ["", "component 1"]
    assert "repair" not in campaign_dataset([off], s)


def test_the_campaign_summary_dataset_and_cli_carry_the_repair():
    from liaison.cli import repair_lines
    from liaison.dataset import _repair_word

    records = [{"setting": "wider-fit", "tried": False},
               {"setting": "wider-fit", "tried": True, "outcome": "repaired", "adopted": True, "repaired_by": "hypothesis 2"},
               {"setting": "wider-fit", "tried": True, "outcome": "no-passing-fit", "adopted": False, "repaired_by": "direction 1+"}]
    summary = selfcheck.repair_summary(records, [4, 5, 6])
    assert summary["n_tried"] == 2 and summary["n_adopted"] == 1 and summary["adopted"] == [5]
    assert summary["repaired_by"] == {"5": "hypothesis 2"} and summary["outcomes"] == {"repaired": 1, "no-passing-fit": 1}
    assert summary["n_flagged_after"] == 1
    assert selfcheck.repair_summary([None, None], [0, 1]) is None
    assert [_repair_word(r) for r in [None, *records]] == ["off", "not tried", "repaired", "no-passing-fit"]
    lines = repair_lines(summary)
    assert lines[0].startswith("repair          wider-fit: 1/2 flagged trials repaired") and "5" in lines[0]
    assert repair_lines(None) == []



def test_the_api_fit_and_the_cli_estimate_report_carry_the_record():
    from liaison.api import fit
    from liaison.cli import _estimate_text, estimate_report

    s = _with(small_scenario("vesta-j2", steps=40, count=12), estimator={"repair": "wider-fit"})
    sim = simulate(s, trial_rng(41, 0))
    f = fit(s, sim.t[1:], sim.z, sim.x0_est, sim.P0)
    assert f.self_check.ok and f.repair == {"setting": "wider-fit", "tried": False}
    report = estimate_report(f.result, None, s.convergence.window_fraction)
    assert report["repair"] == f.repair and "repair:" not in _estimate_text(report)
    tried = {**report, "repair": {"setting": "wider-fit", "tried": True, "outcome": "repaired", "adopted": True,
                                  "repaired_by": "hypothesis 0"}}
    assert "repair: repaired, by hypothesis 0" in _estimate_text(tried)
    off = fit(small_scenario("vesta-j2", steps=40, count=12), sim.t[1:], sim.z, sim.x0_est, sim.P0)
    assert off.repair is None and "repair" not in estimate_report(off.result, None)


def test_the_recorded_decision_is_the_rule_over_the_committed_data():
    """docs/decisions.md row 24 records "not adopted: (b) and (c) fail"; the rule's parts over
    docs/data/repair_study.json must say so (scripts/repair_study.py's ``rule``)."""
    import json
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    sys.path.insert(0, str(root / "scripts"))
    import repair_study

    data = json.loads((root / "docs" / "data" / "repair_study.json").read_text())
    assert data["seed"] == 42
    parts = repair_study.rule(data)
    assert {k: ok for k, (ok, _) in parts.items()} == {"b": False, "c": False, "d": True, "e": True}
    assert "not adopted: (b) and (c) fail" in (root / "docs" / "decisions.md").read_text()
    fault = [c for c in data["cells"].values() if c["kind"] == "fault"]
    assert all(c["adopted"] == 0 and c["flagged"] == c["trials"] for c in fault)
    stress = [c for c in data["cells"].values() if c["kind"] == "stress"]
    assert all(c["catastrophic_flagged"] == c["catastrophic"] and c["trusted_beyond_10"] == 0 for c in stress)


def test_a_campaigns_results_json_carries_the_repair_summary():
    from liaison.cli import summary_table
    from liaison.montecarlo import run_monte_carlo

    s = small_scenario("vesta-j2", steps=40, count=12, trials=2)
    on = run_monte_carlo(_with(s, estimator={"repair": "wider-fit"}), seed=41)
    rep = on.results["summary"]["repair"]
    assert rep["setting"] == "wider-fit" and rep["n_tried"] == on.results["summary"]["self_check"]["n_flagged"]
    assert all(t["repair"]["setting"] == "wider-fit" for t in on.results["trials"])
    assert "repair          wider-fit:" in summary_table(on.results)
    off = run_monte_carlo(s, seed=41)
    assert "repair" not in off.results["summary"] and all("repair" not in t for t in off.results["trials"])
    assert "repair " not in summary_table(off.results)


@pytest.fixture
def client(tmp_path):
    from fastapi.testclient import TestClient

    from app.core.config import get_settings
    from app.main import create_app
    from app.migrate import upgrade

    settings = get_settings(data_dir=tmp_path / "data")
    upgrade(settings)
    with TestClient(create_app(settings), headers={"X-Requested-With": "tests"}) as c:
        yield c


def test_over_http_a_bad_repair_setting_is_a_422_at_its_field_and_a_good_one_is_kept(client):
    base = small_scenario(steps=10, count=12).model_dump(mode="json")
    for change, field in (({"estimator": {"repair": "harder"}}, "estimator.repair"),
                          ({"estimator": {"repair": "wider-fit", "smoother": False}}, "estimator.repair"),
                          ({"truth": {"initial_error_scale": -1.0}}, "truth.initial_error_scale")):
        sc = {**base, **{k: {**base[k], **v} for k, v in change.items()}}
        r = client.post("/api/jobs", json={"scenario": sc, "trials": 1})
        assert r.status_code == 422, r.text
        assert [d["field"] for d in r.json()["detail"]] == [f"scenario.{field}"], r.json()["detail"]
    good = {**base, "estimator": {**base["estimator"], "repair": "wider-fit"},
            "truth": {**base["truth"], "initial_error_scale": 2.0}}
    r = client.post("/api/jobs", json={"scenario": good, "trials": 1})
    assert r.status_code == 201, r.text
    kept = client.get(f"/api/jobs/{r.json()['id']}/scenario").json()
    assert kept["estimator"]["repair"] == "wider-fit" and kept["truth"]["initial_error_scale"] == 2.0
