"""A study on the durable queue with real worker processes: kill -9 mid-study, identical numbers;
and the CLI (this machine, no database) gives the same numbers as the service."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.core.config import get_settings
from app.main import create_app
from service_utils import query, run_migrate, small_scenario, start_worker, stop, wait_for

pytestmark = pytest.mark.slow

LIAISON = str(Path(sys.executable).parent / "liaison")
NOT_COMPARED = ("wall_time_s", "job_id", "dashboard_url", "status", "error", "trials_done", "trials_total")


def body(name="kill"):
    return {"name": name, "base": small_scenario(steps=30, count=16), "trials": 3, "seed": 11,
            "axes": [{"path": "measurement_noise.range_variance", "start": 1e-6, "stop": 1e-4, "count": 2,
                      "spacing": "log"}]}


def numbers(cells):
    return [{k: v for k, v in c.items() if k not in NOT_COMPARED} for c in cells]


def test_kill9_mid_study_then_identical_to_the_cli(tmp_path):
    d = tmp_path / "data"
    run_migrate(d)
    with TestClient(create_app(get_settings(data_dir=d)), headers={"X-Requested-With": "tests"}) as c:
        st = c.post("/api/studies", json=body()).json()
        first_job = st["cells"][0]["job_id"]
        w1 = start_worker(d)
        try:
            wait_for(lambda: query(d, "SELECT 1 FROM job WHERE id = ? AND trials_done >= 1", (first_job,)) and
                     query(d, "SELECT id FROM task WHERE status = 'running'"), timeout=90,
                     what="a trial of the study running after the first one finished")
        finally:
            w1.send_signal(signal.SIGKILL)
            w1.wait()
        orphans = query(d, "SELECT id FROM task WHERE status = 'running'")
        assert orphans, "the killed worker left its task running"
        assert c.get(f"/api/studies/{st['id']}").json()["status"] == "running"
        w2 = start_worker(d)
        try:
            wait_for(lambda: c.get(f"/api/studies/{st['id']}").json()["status"] == "succeeded", timeout=120,
                     period=0.3, what="the study to finish after the kill")
        finally:
            assert stop(w2) == 0
        attempts = dict(query(d, "SELECT id, attempts FROM task"))
        assert all(attempts[t] == 2 for (t,) in orphans)
        served = c.get(f"/api/studies/{st['id']}/results").json()["cells"]

    study_file = tmp_path / "study.json"
    study_file.write_text(json.dumps(body()))
    out = tmp_path / "cli.json"
    proc = subprocess.run([LIAISON, "study", str(study_file), "--out", str(out), "--out", str(tmp_path / "s.nc")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "[2/2] cell 1 (measurement_noise.range_variance=0.0001)" in proc.stderr  # progress per cell
    local = json.loads(out.read_text())["cells"]
    assert numbers(served) == numbers(local)  # the queue after a kill -9 and this machine: the same numbers


def test_study_on_a_real_dask_scheduler_and_worker_pair(tmp_path):
    """`dask scheduler` and `dask worker` as their own processes on loopback; the dispatcher
    (a liaison worker with LIAISON_DASK_SCHEDULER) is the only process that touches SQLite."""
    pytest.importorskip("distributed")
    from service_utils import env, free_port

    dask = str(Path(sys.executable).parent / "dask")
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    d = tmp_path / "data"
    run_migrate(d)
    scheduler = subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                  "--dashboard-address", ":0", "--no-show"], env=env(), cwd=tmp_path,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers = subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--nworkers", "2", "--no-dashboard",
                                "--local-directory", str(tmp_path / "dask")], env=env(), cwd=tmp_path,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    dispatcher = None
    try:
        with TestClient(create_app(get_settings(data_dir=d)), headers={"X-Requested-With": "tests"}) as c:
            b = {**body("dask"), "trials": 2}
            st = c.post("/api/studies", json=b).json()
            dispatcher = start_worker(d, LIAISON_DASK_SCHEDULER=address)
            wait_for(lambda: c.get(f"/api/studies/{st['id']}").json()["status"] == "succeeded", timeout=180,
                     period=0.3, what="the study to finish on Dask")
            served = c.get(f"/api/studies/{st['id']}/results").json()["cells"]
    finally:
        for p in (dispatcher, workers, scheduler):
            if p is not None:
                stop(p)
    study_file = tmp_path / "study.json"
    study_file.write_text(json.dumps(b))
    proc = subprocess.run([LIAISON, "study", str(study_file), "--out", str(tmp_path / "cli.json")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert numbers(served) == numbers(json.loads((tmp_path / "cli.json").read_text())["cells"])


def test_server_restart_mid_study_loses_nothing(tmp_path):
    from service_utils import running_server

    d = tmp_path / "data"
    b = {**body("restart"), "base": small_scenario(steps=60, count=16), "trials": 4}
    with running_server(d, workers=1) as server, server.client() as c:
        st = c.post("/api/studies", json=b).json()
        wait_for(lambda: c.get(f"/api/studies/{st['id']}").json()["progress"]["trials_done"] >= 1, timeout=90,
                 what="the study under way")
        assert server.stop() == 0  # SIGTERM: the worker hands its running trial back
    assert query(d, "SELECT COUNT(*) FROM task WHERE status = 'running'")[0][0] == 0
    with running_server(d, workers=2) as server, server.client() as c:
        wait_for(lambda: c.get(f"/api/studies/{st['id']}").json()["status"] == "succeeded", timeout=180,
                 period=0.3, what="the study to finish after the restart")
        after = c.get(f"/api/studies/{st['id']}/results").json()["cells"]
        ref = c.post("/api/studies", json=b).json()  # the same study, undisturbed
        wait_for(lambda: c.get(f"/api/studies/{ref['id']}").json()["status"] == "succeeded", timeout=180,
                 period=0.3, what="the reference study")
        assert numbers(after) == numbers(c.get(f"/api/studies/{ref['id']}/results").json()["cells"])
