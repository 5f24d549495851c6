"""The figures endpoints over the real HTTP stack: ``liaison serve`` (uvicorn, real SQLite,
a real worker) and httpx. The figures are liaison.figures' own, drawn from the job's Dataset."""

from __future__ import annotations

import numpy as np
import pytest

from liaison import figures
from service_utils import running_server, small_scenario, wait_for

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    d = tmp_path_factory.mktemp("figures") / "data"
    with running_server(d, workers=1) as server, server.client() as c:
        sc = small_scenario(trials=3, seed=7)
        job = c.post("/api/jobs", json={"scenario": sc}).json()
        queued = c.post("/api/jobs", json={"scenario": small_scenario(trials=200, steps=100, count=200)}).json()
        wait_for(lambda: c.get(f"/api/jobs/{job['id']}").json()["status"] == "succeeded", timeout=180, period=0.3,
                 what="the small job to succeed")
        yield c, job["id"], queued["id"]


def test_list_names_every_figure_with_its_url(finished):
    c, job_id, _ = finished
    job = c.get(f"/api/jobs/{job_id}").json()
    assert job["links"]["figures"] == f"/api/jobs/{job_id}/figures"
    r = c.get(job["links"]["figures"], params={"over": "all"})
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["over"] == "all"
    names = [f["name"] for f in doc["figures"]]
    assert names == [*figures.DASHBOARD_FIGURES, "orbits"]
    assert doc["figures"][0]["url"] == f"/api/jobs/{job_id}/figures/rmse_position?over=all"


def test_a_figure_is_plotly_json_with_the_results_numbers(finished):
    c, job_id, _ = finished
    results = c.get(f"/api/jobs/{job_id}/results").json()
    for over in ("converged", "all"):
        r = c.get(f"/api/jobs/{job_id}/figures/rmse_position", params={"over": over})
        assert r.status_code == 200 and r.headers["content-type"].startswith("application/json")
        fig = r.json()
        assert set(fig) >= {"data", "layout"} and fig["layout"]["yaxis"]["type"] == "log"
        sets = results["metrics"]["sets"]
        expected = (sets[over] or sets["all"])["rmse_pos"][0]
        np.testing.assert_allclose(fig["data"][0]["y"], expected, rtol=1e-12)
    psi = c.get(f"/api/jobs/{job_id}/figures/psi").json()  # NaN after the hand-over is null: strict JSON
    assert "NaN" not in c.get(f"/api/jobs/{job_id}/figures/psi").text
    assert psi["data"][0]["name"] == "Ψ(t)" and len(psi["data"][0]["y"]) == len(results["metrics"]["t"])
    orbit = c.get(f"/api/jobs/{job_id}/figures/orbits").json()
    assert orbit["data"][0]["type"] == "scatter3d"


def test_unknown_figure_set_and_job(finished):
    c, job_id, queued = finished
    r = c.get(f"/api/jobs/{job_id}/figures/nope")
    assert r.status_code == 404
    assert "no figure named 'nope'" in r.json()["detail"] and "rmse_position" in r.json()["detail"]
    assert c.get(f"/api/jobs/{job_id}/figures/nees", params={"over": "best"}).status_code == 422
    assert c.get(f"/api/jobs/{queued}/figures/nope").status_code == 409  # the job's state comes first
    assert c.get("/api/jobs/999999/figures").status_code == 404
    r = c.get(f"/api/jobs/{queued}/figures/nees")
    assert r.status_code == 409 and "succeeded" in r.json()["detail"]
