"""The durable queue with real processes and real signals (SIGKILL, SIGTERM)."""

from __future__ import annotations

import json
import signal
import time

import httpx
import pytest
from fastapi.testclient import TestClient

from app.core.config import get_settings
from app.main import create_app
from service_utils import (job_status, parse_sse, query, run_migrate, running_server, small_scenario, start_worker,
                           stop, wait_for)

pytestmark = pytest.mark.slow

FAULT = """
import liaison.montecarlo as _mc
_orig = _mc.run_trial
def _faulty(scenario, trial_index, **kw):
    if scenario.name == "boom" and trial_index == 1:
        raise RuntimeError("synthetic fault in trial 1")
    return _orig(scenario, trial_index, **kw)
_mc.run_trial = _faulty
"""


def api(data_dir):
    return TestClient(create_app(get_settings(data_dir=data_dir)), headers={"X-Requested-With": "tests"})


def submit(client, body) -> int:
    r = client.post("/api/jobs", json=body)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def trial_hashes(data_dir, job_id):
    return query(data_dir, "SELECT trial_index, npz_sha256 FROM task WHERE job_id = ? AND kind = 'trial' "
                           "ORDER BY trial_index", (job_id,))


def test_sigkilled_worker_is_reclaimed_with_identical_results(tmp_path):
    d = tmp_path / "data"
    run_migrate(d)
    body = {"preset": "vesta-j2", "trials": 10, "seed": 3}  # several seconds: the kill lands mid-job
    with api(d) as c:
        jid = submit(c, body)
        w1 = start_worker(d)
        try:
            wait_for(lambda: query(d, "SELECT 1 FROM job WHERE id = ? AND trials_done >= 1", (jid,)) and
                     query(d, "SELECT id FROM task WHERE job_id = ? AND status = 'running'", (jid,)),
                     timeout=60, what="a trial running after the first one finished")
        finally:
            w1.send_signal(signal.SIGKILL)
            w1.wait()
        orphans = query(d, "SELECT id FROM task WHERE job_id = ? AND status = 'running'", (jid,))
        assert orphans, "the killed worker left its task running (lease not yet expired)"
        w2 = start_worker(d)
        try:
            wait_for(lambda: job_status(d, jid) == "succeeded", timeout=90, what="re-claimed job to succeed")
            attempts = dict(query(d, "SELECT id, attempts FROM task WHERE job_id = ?", (jid,)))
            assert all(attempts[t] == 2 for (t,) in orphans)
            ref = submit(c, body)  # an undisturbed run of the same seed
            wait_for(lambda: job_status(d, ref) == "succeeded", timeout=90, what="reference job")
        finally:
            assert stop(w2) == 0
        a, b = c.get(f"/api/jobs/{jid}/results").json(), c.get(f"/api/jobs/{ref}/results").json()
        assert a.pop("job_id") != b.pop("job_id")
        assert a == b
        assert [h for _, h in trial_hashes(d, jid)] == [h for _, h in trial_hashes(d, ref)]  # bit-identical files
        assert not list((d / "jobs").rglob("*.tmp"))


def test_server_restart_loses_nothing(tmp_path):
    d = tmp_path / "data"
    n_trials = 10  # long enough that the first job is still running when the server stops
    body = {"preset": "vesta-j2", "trials": n_trials, "seed": 5}
    with running_server(d, workers=1) as server:
        with server.client() as c:
            ids = [c.post("/api/jobs", json=body).json()["id"] for _ in range(3)]
            wait_for(lambda: c.get(f"/api/jobs/{ids[0]}").json()["progress"]["trials_done"] >= 1, timeout=60,
                     what="first job under way")
        assert server.stop() == 0  # SIGTERM: the worker hands its running task back
    statuses = dict(query(d, "SELECT id, status FROM job"))
    assert statuses[ids[0]] == "running" and statuses[ids[2]] == "queued"
    assert query(d, "SELECT COUNT(*) FROM task WHERE status = 'running'")[0][0] == 0
    assert query(d, "SELECT COUNT(*) FROM task")[0][0] == 3 * (n_trials + 1)  # trials + one aggregate task each
    with running_server(d, workers=2) as server, server.client() as c:
        wait_for(lambda: all(c.get(f"/api/jobs/{i}").json()["status"] == "succeeded" for i in ids), timeout=120,
                 period=0.5, what="all jobs to finish after the restart")
        for i in ids:
            res = c.get(f"/api/jobs/{i}/results").json()
            assert res["summary"]["n_trials"] == n_trials and [t["index"] for t in res["trials"]] == list(range(n_trials))
        first, second = (c.get(f"/api/jobs/{i}/results").json() for i in ids[:2])
        assert first["summary"] == second["summary"]  # same seed, one interrupted: same numbers


def test_cancel_stops_running_job_and_frees_worker(tmp_path):
    d = tmp_path / "data"
    with running_server(d, workers=1) as server, server.client() as c:
        jid = c.post("/api/jobs", json={"preset": "vesta-j2", "trials": 30, "seed": 1}).json()["id"]
        seen = []
        with httpx.stream("GET", f"{server.url}/api/jobs/{jid}/events", timeout=60) as r:
            assert r.headers["content-type"].startswith("text/event-stream")
            buf, cancelled_at = "", None
            for chunk in r.iter_text():
                buf += chunk
                *blocks, buf = buf.split("\n\n")
                for ev in parse_sse("\n\n".join(blocks)):
                    seen.append(ev)
                    if cancelled_at is None and sum(e["event"] == "trial" for e in seen) >= 1 \
                            and seen[-1]["event"] == "step":
                        cancelled_at = time.monotonic()
                        assert c.post(f"/api/jobs/{jid}/cancel").json()["status"] == "cancelled"
        kinds = [e["event"] for e in seen]
        assert "step" in kinds and json.loads(seen[-1]["data"])["status"] == "cancelled"
        step = json.loads(next(e["data"] for e in seen if e["event"] == "step"))
        assert {"trial", "step", "steps", "t", "psi", "J", "sigma_J", "refined"} <= set(step)
        wait_for(lambda: not query(d, "SELECT 1 FROM task WHERE job_id = ? AND status = 'running'", (jid,)),
                 timeout=5, what="the running trial to stop")
        stopped_after = time.monotonic() - cancelled_at
        assert stopped_after < 5.0
        job = c.get(f"/api/jobs/{jid}").json()
        assert job["status"] == "cancelled" and job["progress"]["trials_done"] < 30
        nxt = c.post("/api/jobs", json={"scenario": small_scenario()}).json()["id"]  # the worker is free
        wait_for(lambda: c.get(f"/api/jobs/{nxt}").json()["status"] == "succeeded", timeout=30, what="next job")
    print(f"cancel -> trial stopped in {stopped_after:.2f} s")


def test_failing_trial_fails_its_job_other_jobs_succeed(tmp_path):
    d = tmp_path / "data"
    run_migrate(d)
    with api(d) as c:
        boom = submit(c, {"scenario": small_scenario(name="boom", trials=3)})
        ok = submit(c, {"scenario": small_scenario(name="fine", trials=4)})
        workers = [start_worker(d, code=FAULT) for _ in range(2)]
        try:
            wait_for(lambda: job_status(d, boom) == "failed" and job_status(d, ok) == "succeeded", timeout=60,
                     what="one job failed, the other succeeded")
        finally:
            for w in workers:
                assert stop(w) == 0
        job = c.get(f"/api/jobs/{boom}").json()
        assert job["error"] == "trial 1: RuntimeError: synthetic fault in trial 1"
        trial = c.get(f"/api/jobs/{boom}/trials/1").json()
        assert trial["status"] == "failed" and "synthetic fault" in trial["error"]
        events = parse_sse(c.get(f"/api/jobs/{boom}/events").text)
        assert json.loads(events[-1]["data"])["status"] == "failed"
        assert c.get(f"/api/jobs/{ok}/results").json()["summary"]["n_trials"] == 4


def test_serve_restarts_a_killed_worker(tmp_path):
    import os

    d = tmp_path / "data"
    with running_server(d, workers=1) as server, server.client() as c:
        jid = c.post("/api/jobs", json={"preset": "vesta-j2", "trials": 10, "seed": 2}).json()["id"]  # seconds long
        row = wait_for(lambda: query(d, "SELECT worker_id FROM task WHERE job_id = ? AND status = 'running'", (jid,)),
                       timeout=60, what="a running trial")
        pid = int(row[0][0].split(":")[1])
        os.kill(pid, signal.SIGKILL)
        wait_for(lambda: c.get(f"/api/jobs/{jid}").json()["status"] == "succeeded", timeout=60,
                 what="the job to finish on the restarted worker")
        owners = {w for (w,) in query(d, "SELECT worker_id FROM task WHERE job_id = ?", (jid,))}
        assert any(int(w.split(":")[1]) != pid for w in owners)
