"""liaison.figures draws from the Dataset the same numbers as the results JSON's metrics."""

from __future__ import annotations

import numpy as np
import plotly.graph_objects as go
import pytest

import liaison
from conftest import small_scenario
from liaison import figures


@pytest.fixture(scope="module")
def campaign():
    s = small_scenario(steps=10, count=12, trials=4)
    d = s.model_dump()
    d["convergence"].update(J_rel_tolerance={"J2": 2e-3}, state_sigma_bound=10.0)
    return liaison.run(d, seed=3)


@pytest.fixture(scope="module")
def ds(campaign):
    return campaign.to_xarray()


def _y(fig, name):
    return np.array(next(tr.y for tr in fig.data if tr.name == name), float)


def test_the_campaign_has_both_verdicts(campaign):
    conv = [t.converged for t in campaign.trials]
    assert any(conv) and not all(conv)  # (seeded) so the converged-trials selection below is exercised


def test_rmse_and_bounds_equal_the_json_metrics(campaign, ds):
    M = campaign.results["metrics"]
    np.testing.assert_allclose(_y(figures.rmse_state(ds, "position"), "S/C 1"), M["rmse_pos"][0], rtol=1e-12)
    np.testing.assert_allclose(_y(figures.rmse_state(ds, "velocity"), "S/C 2"), M["rmse_vel"][1], rtol=1e-12)
    np.testing.assert_allclose(_y(figures.rmse_J(ds), "J₂ RMSE"), M["rmse_J"][0], rtol=1e-12)
    fig = figures.state_consistency(ds, 2, "velocity")
    est = [np.array(tr.y) for tr in fig.data if tr.name == "estimated ±3σ"]
    emp = [np.array(tr.y) for tr in fig.data if tr.name == "empirical ±3σ"]
    np.testing.assert_allclose(est[0], M["sigma3_est"][9], rtol=1e-12)  # +3 sigma of sc2 vx
    np.testing.assert_allclose(est[1], -np.array(M["sigma3_est"][9]), rtol=1e-12)
    np.testing.assert_allclose(emp[0], M["sigma3_emp"][9], rtol=1e-9)
    fig = figures.J_consistency(ds)
    np.testing.assert_allclose(np.array(next(tr.y for tr in fig.data if tr.name == "estimated ±3σ")),
                               M["J_sigma3_est"][0], rtol=1e-12)
    n_gray = np.isnan(np.array(fig.data[0].y, float)).sum()
    assert n_gray == campaign.summary["n_converged"]  # one NaN-separated line per statistics trial


def test_nees_nis_with_bands(campaign, ds):
    M = campaign.results["metrics"]
    f = figures.nees(ds)
    np.testing.assert_allclose(_y(f, "average NEES"), M["nees"], rtol=1e-12)
    assert sorted(_y(f, "95 % band").tolist()) == pytest.approx([M["nees_band"][1]] * 2)
    f = figures.nis(ds)
    np.testing.assert_allclose(_y(f, "average NIS"), M["nis"], rtol=1e-12)
    assert f.layout.yaxis.title.text == "NIS" and f.layout.xaxis.title.text == "time since t0 (h)"


def test_psi_refinements_orbits_and_all(campaign, ds):
    tr = campaign.trials[1]
    f = figures.psi(ds, trial=1)
    np.testing.assert_array_equal(_y(f, "Ψ(t)"), tr.psi)
    assert len(next(t for t in f.data if t.name == "grid refined").x) == len(tr.refine_steps)
    h = figures.refinement_histogram(ds)
    assert len(h.data[0].x) == sum(len(t.refine_steps) for t in campaign.trials)
    o = figures.orbits(ds)
    assert {t.name for t in o.data} == {"S/C 1 true", "S/C 1 estimated", "S/C 2 true", "S/C 2 estimated"}
    figs = figures.all_figures(ds)
    assert len(figs) == 13 and all(isinstance(f, go.Figure) for f in figs.values())
    assert all(f.layout.title.text for f in figs.values())
    for f in figs.values():
        assert "NaN" not in f.to_json()  # serialisable to strict JSON (Psi is NaN after a hand-over)


def test_figures_from_a_netcdf_file(campaign, tmp_path):
    path = campaign.to_netcdf(tmp_path / "c.nc")
    ds = liaison.open_results(path)
    np.testing.assert_allclose(_y(figures.nees(ds), "average NEES"), campaign.results["metrics"]["nees"], rtol=1e-12)


@pytest.mark.parametrize("over", ["all", "crlb5"])
def test_every_statistics_set_matches_the_json(campaign, ds, over):
    M = campaign.results["metrics"]["sets"][over]
    np.testing.assert_allclose(_y(figures.nees(ds, over), "average NEES"), M["nees"], rtol=1e-12)
    np.testing.assert_allclose(_y(figures.rmse_state(ds, "position", over), "S/C 2"), M["rmse_pos"][1], rtol=1e-12)
    assert over in figures.nees(ds, over).layout.title.text


def test_unknown_set_is_refused(ds):
    with pytest.raises(ValueError, match="over must be one of"):
        figures.nees(ds, "best")
