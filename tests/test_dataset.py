"""The campaign Dataset, NetCDF from the CLI and from the API, and the notebook API surface."""

from __future__ import annotations

import importlib
import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from fastapi.testclient import TestClient

import liaison
from conftest import small_scenario
from liaison.dataset import campaign_dataset, open_results
from liaison.montecarlo import TrialResult

LIAISON = str(Path(sys.executable).parent / "liaison")


@pytest.fixture(scope="module")
def campaign():
    return liaison.run(small_scenario(steps=8, count=12, trials=2), seed=4)


def test_dims_coords_and_units_everywhere(campaign):
    ds = campaign.to_xarray()
    K1 = 9
    assert dict(ds.sizes).items() >= {"trial": 2, "step": K1, "state": 12, "state2": 12, "coefficient": 1}.items()
    assert ds["x_est"].dims == ("trial", "step", "state") and ds["P"].dims == ("trial", "step", "state", "state2")
    assert ds["t"].attrs["units"] == "s" and list(ds["coefficient"].values) == ["J2"]
    assert list(ds["state"].values[:4]) == ["sc1_x", "sc1_y", "sc1_z", "sc1_vx"]
    for name, var in {**ds.data_vars, **ds.coords}.items():
        assert var.attrs.get("units") and var.attrs.get("long_name"), name
    assert json.loads(ds.attrs["scenario_json"]) == campaign.scenario.model_dump(mode="json")
    assert ds.attrs["seed"] == 4 and ds.attrs["engine_version"] == liaison.__version__
    assert list(ds["criterion"].values) == ["rule", "paper_3sigma", "nees", "nis", "crlb5", "converged"]
    np.testing.assert_array_equal(ds["verdict"].sel(criterion="converged").values, ds["converged"].values)
    assert ds["crlb_sigma_J"].dims == ("trial", "coefficient") and (ds["crlb_sigma_J"].values > 0).all()


def test_dataset_holds_the_trials_numbers(campaign):
    ds = campaign.to_xarray()
    for i, tr in enumerate(campaign.trials):
        np.testing.assert_array_equal(ds["P"].values[i], tr.P)
        np.testing.assert_array_equal(np.diagonal(ds["P"].values[i], axis1=1, axis2=2), tr.P_diag)
        np.testing.assert_array_equal(ds["x_true"].values[i], tr.x_true)
        np.testing.assert_array_equal(ds["nis"].values[i, 1:], tr.nis)
        np.testing.assert_array_equal(ds["innovation"].values[i, 1:], tr.innovation)
        assert np.isnan(ds["nis"].values[i, 0]) and np.isnan(ds["z"].values[i, 0]).all()
        assert list(np.flatnonzero(ds["refined"].values[i])) == tr.refine_steps
        assert bool(ds["converged"].values[i]) == tr.converged
    P = ds["P"].values
    np.testing.assert_allclose(P, np.swapaxes(P, -1, -2), rtol=1e-12, atol=0)
    assert (np.linalg.eigvalsh(P) > 0).all()


def test_trial_files_round_trip_and_old_files_without_P(campaign):
    tr = campaign.trials[0]
    back = TrialResult.from_arrays(tr.to_arrays())
    np.testing.assert_array_equal(back.P, tr.P)
    old = {k: v for k, v in tr.to_arrays().items() if k not in ("P", "innovation")}
    legacy = TrialResult.from_arrays(old)
    assert legacy.P is None and legacy.innovation is None
    ds = campaign_dataset([legacy], campaign.scenario)
    P = ds["P"].values[0]
    np.testing.assert_array_equal(np.diagonal(P, axis1=1, axis2=2), tr.P_diag)
    assert np.isnan(P[:, 0, 1]).all() and np.isnan(ds["innovation"].values[0, 1:]).all()


def test_netcdf_round_trip_with_plain_xarray(campaign, tmp_path):
    ds = campaign.to_xarray()
    path = campaign.to_netcdf(tmp_path / "c.nc")
    with xr.open_dataset(path) as plain:
        xr.testing.assert_identical(plain.load(), ds)
    assert open_results(path).equals(liaison.open_results(path))


def _check_same_numbers(ds: xr.Dataset, results: dict) -> None:
    assert ds.sizes["trial"] == len(results["trials"])
    for i, item in enumerate(results["trials"]):
        assert int(ds["trial"].values[i]) == item["index"]
        assert ds["J_final"].values[i].tolist() == item["J_final"]  # the pipeline's answer (the smoother's)
        assert ds["sigma_J_final"].values[i].tolist() == item["sigma_J_final"]
        assert ds["J_est"].values[i, -1].tolist() == item["stages"]["handover"]["J"]  # the filter's last step
        assert bool(ds["converged"].values[i]) == item["converged"]
        assert ds["nu0"].values[i].tolist() == item["nu0_deg"]
        assert float(ds["nees"].values[i, -1]) == item["nees_final"]
        assert int(ds["n_refinements"].values[i]) == item["n_refinements"]
        err = ds["x_est"].values[i, -1] - ds["x_true"].values[i, -1]
        assert [float(np.linalg.norm(err[0:3])), float(np.linalg.norm(err[6:9]))] == item["pos_err_final_km"]
        assert ds["nees"].values[i].tolist() == item["nees"]
        assert [None if np.isnan(v) else v for v in ds["crlb_sigma_J"].values[i].tolist()] == item["crlb_sigma_J"]
        names = [str(n) for n in ds["criterion"].values]
        assert names == list(item["criteria"])
        for k, name in enumerate(names):
            assert bool(ds["verdict"].values[i, k]) == item["criteria"][name]["pass"]
            if not item["criteria"][name]["pass"]:
                assert str(ds["verdict_reason"].values[i, k]) == item["criteria"][name]["reason"]
        assert int(ds["handover_step"].values[i]) == (-1 if item["handover_step"] is None else item["handover_step"])
        assert int(ds["stop_step"].values[i]) == (-1 if item["stop_step"] is None else item["stop_step"])
    assert ds["t"].values.tolist() == results["metrics"]["t"]
    assert json.loads(ds.attrs["summary_json"])["J_final_mean"] == results["summary"]["J_final_mean"]
    assert json.loads(ds.attrs["scenario_json"]) == results["scenario"] and ds.attrs["seed"] == results["seed"]


SMALL = dict(steps=8, count=12, trials=2)


@pytest.fixture(scope="module")
def cli_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    scen = d / "s.json"
    scen.write_text(small_scenario(**SMALL).model_dump_json())
    proc = subprocess.run([LIAISON, "run", str(scen), "--seed", "9", "--quiet", "--out", str(d / "r.json"),
                           "--out", str(d / "r.nc")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "results JSON written" in proc.stdout and "campaign NetCDF written" in proc.stdout
    return d


def test_cli_netcdf_holds_the_json_numbers(cli_files):
    results = json.loads((cli_files / "r.json").read_text())
    with xr.open_dataset(cli_files / "r.nc") as ds:
        _check_same_numbers(ds.load(), results)


def test_api_results_nc_holds_the_json_numbers_and_equals_the_cli_file(tmp_path, cli_files):
    from app.core.config import get_settings
    from app.main import create_app
    from app.migrate import upgrade
    from app.worker.runner import Worker

    settings = get_settings(data_dir=tmp_path / "data", lease_s=5, poll_s=0.05, flush_s=0.05)
    upgrade(settings)
    body = {"scenario": json.loads(small_scenario(**SMALL).model_dump_json()), "seed": 9}
    with TestClient(create_app(settings)) as c:
        job = c.post("/api/jobs", json=body)
        assert job.status_code == 201, job.text
        job_id = job.json()["id"]
        assert c.get(f"/api/jobs/{job_id}/results.nc").status_code == 409  # not run yet
        Worker(settings).run(idle_exit=True)
        assert c.get(f"/api/jobs/{job_id}").json()["links"]["results_nc"] == f"/api/jobs/{job_id}/results.nc"
        results = c.get(f"/api/jobs/{job_id}/results").json()
        nc = c.get(f"/api/jobs/{job_id}/results.nc")
    assert nc.status_code == 200 and nc.headers["content-type"] == "application/x-netcdf"
    path = tmp_path / "api.nc"
    path.write_bytes(nc.content)
    with xr.open_dataset(path) as api_ds, xr.open_dataset(cli_files / "r.nc") as cli_ds:
        api_ds, cli_ds = api_ds.load(), cli_ds.load()
    _check_same_numbers(api_ds, results)
    for name in ("x_true", "x_est", "P", "J_est", "sigma_J", "psi", "nees", "nis", "innovation", "z", "converged"):
        xr.testing.assert_identical(api_ds[name], cli_ds[name])


def test_top_level_names_never_shadow_a_submodule():
    submodules = {m.name for m in pkgutil.iter_modules(liaison.__path__)}
    assert {"estimator", "crlb", "api", "dataset"} <= submodules
    assert not submodules & set(liaison.__all__)
    for name in submodules:
        importlib.import_module(f"liaison.{name}")
    for name in ("preset", "run", "fit", "bound", "open_results"):
        assert callable(getattr(liaison, name)) and not isinstance(getattr(liaison, name), type(liaison)), name
    assert set(liaison.__all__) <= set(dir(liaison))


def test_import_liaison_stays_light():
    code = "import sys, liaison; print(','.join(m for m in ('xarray', 'numba', 'liaison.api') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ""


def test_preset_fit_and_bound():
    s = liaison.preset("vesta-j2")
    assert s.name == "vesta-j2" and liaison.preset("vesta-j2") is not s
    with pytest.raises(KeyError):
        liaison.preset("pluto")
    s = small_scenario(steps=10, count=12)
    from liaison.simulate import simulate, trial_rng

    sim = simulate(s, trial_rng(0, 0))
    fit = liaison.fit(s, sim.t[1:], sim.z, x0=sim.x0_est, P0=sim.P0)
    truth = s.true_coefficients()["J2"]
    assert abs(fit.J["J2"] - truth) < 0.01 * truth and fit.sigma_J["J2"] > 0
    fds = fit.to_xarray()
    assert fds["P"].dims == ("step", "state", "state2") and np.isnan(fds["nis"].values[0])
    with pytest.raises(ValueError, match="true_anomaly"):
        liaison.fit(s, sim.t[1:], sim.z)
    b = liaison.bound(s)
    assert b["J_names"] == ["J2"] and 0 < b["sigma_J"][0] < 1e-3
    spread = liaison.bound(s, samples=2)
    assert spread["n"] == 2 and "samples" not in spread
    with pytest.raises(ValueError):
        liaison.bound(s, nu0_deg=[0, 0], samples=2)


def test_run_accepts_names_dicts_and_rejects_bad_input():
    with pytest.raises(Exception, match="trials"):
        liaison.run("vesta-j2", trials=0)
    with pytest.raises(ValueError, match="workers"):
        liaison.run(small_scenario(steps=4, count=12), workers=0)
    with pytest.raises(TypeError):
        liaison.run(42)
