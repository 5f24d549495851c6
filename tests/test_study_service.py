"""Design studies through the real app: real SQLite file (Alembic schema), real workers."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import xarray as xr

from app.worker.runner import Worker
from service_utils import parse_sse, small_scenario
from test_service_api import make

AXES = [{"path": "measurement_noise.range_variance", "values": [1e-6, 1e-5]}, {"path": "orbits.1.i", "values": [60, 90]}]


def study_body(trials=2, seed=3, axes=AXES, **kw):
    return {"name": "tiny", "base": small_scenario(steps=8, count=12), "axes": axes, "trials": trials, "seed": seed, **kw}


@pytest.fixture
def svc(tmp_path):
    settings, client = make(tmp_path)
    with client:
        yield settings, client


def test_study_runs_as_ordinary_jobs_with_common_random_numbers(svc):
    settings, c = svc
    r = c.post("/api/studies", json=study_body())
    assert r.status_code == 201, r.text
    st = r.json()
    assert st["status"] == "queued" and st["shape"] == [2, 2] and len(st["cells"]) == 4
    assert st["progress"] == {"cells_done": 0, "cells_total": 4, "trials_done": 0, "trials_total": 8, "fraction": 0.0}
    jobs = [c.get(f"/api/jobs/{cell['job_id']}").json() for cell in st["cells"]]
    assert {j["seed"] for j in jobs} == {3} and {j["trials"] for j in jobs} == {2}  # a cell is an ordinary job
    assert c.get(f"/api/jobs/{jobs[3]['id']}/scenario").json()["orbits"][1]["i"] == 90

    Worker(settings).run(idle_exit=True)
    st = c.get(f"/api/studies/{st['id']}").json()
    assert st["status"] == "succeeded" and st["progress"]["cells_done"] == 4

    res = c.get(f"/api/studies/{st['id']}/results").json()
    assert res["complete"] and [cell["values"] for cell in res["cells"]][1] == {
        "measurement_noise.range_variance": 1e-6, "orbits.1.i": 90}
    for cell in res["cells"]:
        assert 0 <= cell["convergence_ci_low"] <= cell["convergence_rate"] <= cell["convergence_ci_high"] <= 1
        assert cell["crlb_sigma_J2"] > 0 and cell["wall_time_s"] >= 0 and cell["anees"] > 0
    # the same cell run again alone, as an ordinary job with the study's seed, gives the same numbers
    one = c.post("/api/jobs", json={"scenario": c.get(f"/api/jobs/{jobs[2]['id']}/scenario").json()}).json()
    Worker(settings).run(idle_exit=True)
    alone = c.get(f"/api/jobs/{one['id']}").json()["summary"]
    assert alone["crlb_sigma_J_median"][0] == res["cells"][2]["crlb_sigma_J2"]
    assert alone["J_rmse_final"][0] == res["cells"][2]["J_rmse_J2"]
    # common random numbers: every cell's trial i starts from the same initial true anomalies
    nu0 = {tuple(np.round(c.get(f"/api/jobs/{j['id']}/trials/0").json()["series"]["nu0_deg"], 9)) for j in jobs}
    assert len(nu0) == 1

    ds = xr.open_dataset(io.BytesIO(c.get(f"/api/studies/{st['id']}/results.nc").content), engine="scipy")
    assert ds.convergence_rate.dims == ("measurement_noise_range_variance", "orbits_1_i")
    assert ds.orbits_1_i.attrs["units"] == "degree" and ds.measurement_noise_range_variance.attrs["units"] == "km2"
    assert ds.pos_rmse_sc1_km.attrs["units"] == "km"
    assert float(ds.crlb_sigma_J2.sel(orbits_1_i=90).isel(measurement_noise_range_variance=0)) == res["cells"][1]["crlb_sigma_J2"]
    assert int(ds.job_id.values[1, 1]) == jobs[3]["id"]

    csv = c.get(f"/api/studies/{st['id']}/results.csv").text.splitlines()
    assert csv[0].startswith("measurement_noise.range_variance,orbits.1.i,") and len(csv) == 5

    events = parse_sse(c.get(f"/api/studies/{st['id']}/events").text)  # finished: the stream closes by itself
    cells = [json.loads(e["data"]) for e in events if e["event"] == "cell"]
    assert sorted(x["cell"] for x in cells) == [0, 1, 2, 3] and all(x["status"] == "succeeded" for x in cells)
    assert events[-1]["event"] == "status" and json.loads(events[-1]["data"])["status"] == "succeeded"
    ids = [int(e["id"]) for e in events if e["event"] == "cell"]
    assert ids == sorted(ids)
    resumed = parse_sse(c.get(f"/api/studies/{st['id']}/events", headers={"Last-Event-ID": str(ids[-2])}).text)
    assert [json.loads(e["data"])["cell"] for e in resumed if e["event"] == "cell"] == [cells[-1]["cell"]]

    assert c.post(f"/api/studies/{st['id']}/cancel").status_code == 409  # nothing left to cancel
    listed = c.get("/api/studies").json()
    assert listed["total"] == 1 and listed["items"][0]["id"] == st["id"]
    assert c.delete(f"/api/studies/{st['id']}").status_code == 204
    assert c.get(f"/api/studies/{st['id']}").status_code == 404
    assert c.get(f"/api/jobs/{jobs[0]['id']}").status_code == 404  # its cells' jobs went with it
    assert c.get(f"/api/jobs/{one['id']}").status_code == 200


def test_cancel_stops_every_cell(svc):
    settings, c = svc
    st = c.post("/api/studies", json=study_body()).json()
    r = c.post(f"/api/studies/{st['id']}/cancel")
    assert r.status_code == 200 and r.json()["status"] == "cancelled"
    assert {cell["status"] for cell in r.json()["cells"]} == {"cancelled"}
    Worker(settings).run(idle_exit=True)  # nothing left to claim
    assert c.get(f"/api/studies/{st['id']}").json()["progress"]["trials_done"] == 0
    assert c.post("/api/studies/999/cancel").status_code == 404


@pytest.mark.parametrize("change, field, words", [
    ({"axes": [{"path": "orbits.1.i", "values": [90, 200]}]}, "cells.1.orbits.1.i", "cell 1 (orbits.1.i = 200)"),
    ({"axes": [{"path": "orbits.2.i", "values": [90]}]}, "axes.0.path", "no field 'orbits.2.i'"),
    ({"axes": [{"path": "seed", "values": [1, 2]}]}, "axes.0.path", "common random numbers"),
    ({"axes": [{"path": "mmae.grids.J2.count", "values": [4, 12]}]}, "cells.0.mmae.psi_threshold", "can never trigger"),
    ({"axes": [{"path": "orbits.1.i", "start": 1}]}, "axes.0", "all of 'start', 'stop' and 'count'"),
    ({"trials": 5000, "axes": [{"path": "orbits.1.i", "start": 10, "stop": 170, "count": 100}]}, "trials", "(100 cells), over the limit"),
])
def test_bad_studies_are_422_naming_the_field_and_cell(svc, change, field, words):
    _, c = svc
    body = {**study_body(), **change}
    r = c.post("/api/studies", json=body)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"][0]
    assert detail["field"] == field and words in detail["msg"], r.json()
    assert c.get("/api/studies").json()["total"] == 0  # nothing queued


def test_bounds_only_study_on_the_queue_matches_the_monte_carlo_cells(svc):
    settings, c = svc
    mc = c.post("/api/studies", json=study_body()).json()
    st = c.post("/api/studies", json=study_body(mode="bounds")).json()
    assert st["mode"] == "bounds" and st["progress"]["trials_total"] == 4  # one unit per cell
    Worker(settings).run(idle_exit=True)
    bounds = c.get(f"/api/studies/{st['id']}/results").json()
    assert bounds["status"] == "succeeded" and bounds["complete"]
    campaign = c.get(f"/api/studies/{mc['id']}/results").json()["cells"]
    for b, m in zip(bounds["cells"], campaign):  # the same anomalies (common random numbers), the same bound
        assert b["values"] == m["values"] and b["crlb_sigma_J2"] == pytest.approx(m["crlb_sigma_J2"], rel=1e-12)
        assert b["crlb_sigma_J2_min"] <= b["crlb_sigma_J2"] <= b["crlb_sigma_J2_max"]
    ds = xr.open_dataset(io.BytesIO(c.get(f"/api/studies/{st['id']}/results.nc").content), engine="scipy")
    assert ds.attrs["study_mode"] == "bounds" and "convergence_rate" not in ds
