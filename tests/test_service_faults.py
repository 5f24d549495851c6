"""Issue 9: the faults found by attacking the service, one test each (real SQLite file,
real worker code and processes, real signals, the real HTTP stack through httpx)."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import time

import pytest
from fastapi.testclient import TestClient

from app.core.config import get_settings
from app.main import create_app
from app.migrate import upgrade
from app.worker.runner import Worker
from service_utils import query, run_migrate, small_scenario, start_worker, stop, wait_for

JSON_HDR = {"content-type": "application/json"}


def make(tmp_path, headers=None, **overrides):
    settings = get_settings(data_dir=tmp_path / "data", lease_s=5, poll_s=0.05, flush_s=0.05, **overrides)
    upgrade(settings)
    return settings, TestClient(create_app(settings), headers=headers)


@pytest.fixture
def svc(tmp_path):
    settings, client = make(tmp_path, headers={"X-Requested-With": "tests"})
    with client:
        yield settings, client


def submit(c, scenario: dict, **extra) -> int:
    r = c.post("/api/jobs", json={"scenario": scenario, **extra})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def drain(settings) -> None:
    Worker(settings).run(idle_exit=True)


def task_rows(settings, job_id):
    con = sqlite3.connect(settings.db_path)
    try:
        return con.execute("SELECT trial_index, status, attempts, error FROM task WHERE job_id = ? "
                           "ORDER BY trial_index", (job_id,)).fetchall()
    finally:
        con.close()


# --- defect 1: a failure while storing a result is not a killed worker ---------------------------

def test_nonfinite_summary_fails_the_trial_at_once_with_its_cause(svc):
    settings, c = svc
    sc = small_scenario(trials=1)
    sc["body"]["J2"] = 5e-324  # J_rel_error_final = |J - 5e-324| / 5e-324 = inf
    jid = submit(c, sc)
    drain(settings)
    job = c.get(f"/api/jobs/{jid}").json()
    assert job["status"] == "failed", job
    assert "non-finite" in job["error"] and "J_rel_error_final" in job["error"], job["error"]
    assert "killed" not in job["error"]
    trial = [r for r in task_rows(settings, jid) if r[0] == 0][0]
    assert trial[1] == "failed" and trial[2] == 1  # not retried


def test_storage_failure_is_recorded_shown_in_health_and_retried(svc):
    settings, c = svc
    jid = submit(c, small_scenario(trials=1))
    blocker = settings.data_dir / "jobs" / str(jid)
    blocker.parent.mkdir(parents=True, exist_ok=True)
    blocker.write_text("a file where the job folder should be")  # every result write fails (OSError)
    drain(settings)
    job = c.get(f"/api/jobs/{jid}").json()
    assert job["status"] in ("queued", "running"), job  # paused, not failed, not lost
    assert job["storage_error"] and "jobs" in job["storage_error"], job
    trial = [r for r in task_rows(settings, jid) if r[0] == 0][0]
    assert trial[1] == "queued" and trial[2] == 0 and "storage" in trial[3], trial  # the attempt is not counted
    health = c.get("/api/health").json()
    assert health["status"] == "degraded" and health["storage"]["ok"] is False, health
    assert "jobs" in health["storage"]["error"]
    blocker.unlink()  # storage can be written again
    con = sqlite3.connect(settings.db_path)
    con.execute("UPDATE task SET not_before = 0")  # skip the backoff wait
    con.commit()
    con.close()
    drain(settings)
    assert c.get(f"/api/jobs/{jid}").json()["status"] == "succeeded"
    health = c.get("/api/health").json()
    assert health["status"] == "ok" and health["storage"]["ok"] is True, health


# --- defect 2: a full disk ---------------------------------------------------------------------------

def _mount_tmpfs(path, size="3m") -> bool:
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        return False
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True).returncode == 0


def test_full_disk_pauses_the_job_with_a_reason_and_health_says_so(tmp_path):
    mnt = tmp_path / "small-disk"
    if not _mount_tmpfs(mnt):
        pytest.skip("needs root to mount a small tmpfs (a real full disk)")
    try:
        settings = get_settings(data_dir=mnt / "data", lease_s=5, poll_s=0.05, flush_s=0.05)
        upgrade(settings)
        with TestClient(create_app(settings)) as c:
            jid = submit(c, small_scenario(trials=2))
            filler = mnt / "filler"
            with open(filler, "wb") as f:  # fill the disk
                try:
                    while True:
                        f.write(b"\0" * 65536)
                except OSError:
                    pass
            r = c.post("/api/jobs", json={"scenario": small_scenario(trials=1, seed=99)})
            assert r.status_code == 503, r.text  # the WAL cannot grow: a JSON 503, never a plain-text 500
            assert r.headers["content-type"].startswith("application/json")
            assert "storage" in r.json()["detail"] and "full" in r.json()["detail"]
            health = c.get("/api/health")
            assert health.status_code == 200 and health.json()["storage"]["ok"] is False, health.text
            assert health.json()["status"] == "degraded"
            drain(settings)
            job = c.get(f"/api/jobs/{jid}").json()
            assert job["status"] != "succeeded"
            filler.unlink()
            con = sqlite3.connect(settings.db_path)
            con.execute("UPDATE task SET not_before = 0")
            con.commit()
            con.close()
            drain(settings)
            assert c.get(f"/api/jobs/{jid}").json()["status"] == "succeeded"
            assert c.get("/api/health").json()["storage"]["ok"] is True
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_worker_backs_off_when_the_database_cannot_be_written(tmp_path, caplog):
    """A claim that fails (here: a read-only database file) is retried with a growing wait, not in a hot loop."""
    import logging
    import threading

    settings = get_settings(data_dir=tmp_path / "data", poll_s=0.01)
    upgrade(settings)
    w = Worker(settings)
    failures = []
    orig = w.run_once

    def run_once():
        failures.append(time.monotonic())
        raise sqlite3.OperationalError("database or disk is full")

    w.run_once = run_once
    t = threading.Thread(target=w._loop, args=(False,), daemon=True)
    with caplog.at_level(logging.WARNING, logger="liaison.worker"):
        t.start()
        time.sleep(2.0)
        w.shutdown.set()
        t.join(5)
    w.run_once = orig
    assert 2 <= len(failures) <= 6, len(failures)  # 0.01 s polls would give ~200
    tracebacks = [r for r in caplog.records if r.exc_info]
    assert len(tracebacks) <= 1


# --- defect 3: the budget counts memory, substeps and stored bytes ---------------------------------------

def test_budget_refuses_memory_substeps_and_stored_bytes(svc):
    _, c = svc
    sc = small_scenario(trials=1, steps=1)
    sc["mmae"]["grids"] = {"J2": {"min": 1e-3, "max": 1e-1, "count": 10000, "spacing": "log"},
                           "J3": {"min": -1e-2, "max": -1e-4, "count": 10000, "spacing": "log"}}
    r = c.post("/api/jobs", json={"scenario": sc})
    assert r.status_code == 422, r.text
    d = r.json()["detail"][0]
    assert d["field"] == "scenario.mmae.grids" and "memory" in d["msg"] and "GiB" in d["msg"], d

    sc = small_scenario(trials=2000, steps=1000)
    sc["propagator_substeps"] = 100
    r = c.post("/api/jobs", json={"scenario": sc})
    assert r.status_code == 422 and "substeps" in r.json()["detail"][0]["msg"], r.text

    sc = small_scenario(trials=30, steps=100000, count=1)
    sc["mmae"]["grids"]["J2"] = {"min": 0.03, "max": 0.03, "count": 1, "spacing": "log"}
    r = c.post("/api/jobs", json={"scenario": sc})
    assert r.status_code == 422, r.text
    d = r.json()["detail"][0]
    assert "store" in d["msg"] and "GiB" in d["msg"] and d["field"] in ("scenario.steps", "scenario.trials"), d


def test_every_preset_fits_the_default_budget(svc):
    _, c = svc
    for name in ("ceres-j2", "vesta-j2", "vesta-j2j3"):
        r = c.post("/api/jobs", json={"preset": name})
        assert r.status_code == 201, (name, r.text)


def test_large_csv_download_is_streamed(svc):
    settings, c = svc
    jid = submit(c, small_scenario(trials=2))
    drain(settings)
    with c.stream("GET", f"/api/jobs/{jid}/trials/0.csv") as r:
        assert r.status_code == 200 and "content-length" not in r.headers  # chunked, not one buffer
        rows = b"".join(r.iter_bytes()).decode().strip().splitlines()
    assert len(rows) == 12
    with c.stream("GET", f"/api/jobs/{jid}/results.npz") as r:
        assert r.status_code == 200
        body = b"".join(r.iter_bytes())
    import io

    import numpy as np
    assert "trial1/psi" in np.load(io.BytesIO(body), allow_pickle=False).files


# --- defect 4: ids are never reused ------------------------------------------------------------------------

def test_ids_are_never_reused_after_a_delete(svc):
    settings, c = svc
    first = submit(c, small_scenario(trials=1))
    sid = c.post("/api/scenarios", json=small_scenario(name="kept")).json()["id"]
    tasks_before = query(settings.data_dir, "SELECT MAX(id) FROM task")[0][0]
    assert c.delete(f"/api/jobs/{first}").status_code == 204
    assert c.delete(f"/api/scenarios/{sid}").status_code == 204
    second = submit(c, small_scenario(trials=1, seed=8))
    assert second > first
    assert c.get(f"/api/jobs/{first}").status_code == 404 and c.get(f"/api/jobs/{first}/results").status_code == 404
    assert query(settings.data_dir, "SELECT MIN(id) FROM task")[0][0] > tasks_before
    assert c.post("/api/scenarios", json=small_scenario(name="kept2")).json()["id"] > sid


def test_migration_seeds_sequences_from_every_id_ever_used(tmp_path):
    settings = get_settings(data_dir=tmp_path / "data")
    upgrade(settings, "0001")
    con = sqlite3.connect(settings.db_path)
    now = "2026-01-01 00:00:00.000000"
    for jid in (1, 2, 3):
        con.execute("INSERT INTO job (id, name, trials, seed, engine_version, scenario_sha256, status, scenario_json, "
                    "trials_done, cancel_requested, created_at) VALUES (?, 'j', 1, 0, 'x', 's', 'succeeded', '{}', 1, 0, ?)",
                    (jid, now))
        con.execute("INSERT INTO task (id, job_id, kind, trial_index, status, attempts) VALUES (?, ?, 'trial', 0, "
                    "'succeeded', 1)", (10 + jid, jid))
    con.execute("PRAGMA foreign_keys=OFF")
    con.execute("INSERT INTO event (job_id, type, data, created_at) VALUES (5, 'progress', '{}', 0)")  # job 5: events only
    con.execute("DELETE FROM job WHERE id = 3")
    con.execute("INSERT INTO scenario (id, name, sha256, content, created_at) VALUES (4, 's', 'h', '{}', ?)", (now,))
    con.commit()
    con.close()
    (settings.data_dir / "jobs" / "7").mkdir(parents=True)  # job 7: only its folder is left
    upgrade(settings)
    with TestClient(create_app(settings)) as c:
        jid = submit(c, small_scenario(trials=1))
        assert jid == 8
        assert c.get(f"/api/jobs/{jid}").json()["scenario_id"] == 5  # the job's inline scenario, stored after id 4
        sid = c.post("/api/scenarios", json=small_scenario(name="s6")).json()["id"]
        assert sid == 6 and c.delete(f"/api/scenarios/{sid}", headers={"X-Requested-With": "t"}).status_code == 204
        assert c.post("/api/scenarios", json=small_scenario(name="s7")).json()["id"] == 7
    assert query(settings.data_dir, "SELECT MIN(id) FROM task WHERE job_id = 8")[0][0] > 13


# --- defect 5: no cross-site writes ---------------------------------------------------------------------------

def test_cross_site_simple_requests_are_refused(svc):
    _, dashboard = svc
    jid = submit(dashboard, small_scenario(trials=1))
    c = TestClient(dashboard.app)  # no custom header by default
    evil = {"Origin": "http://evil.example", "Content-Type": "text/plain"}
    r = c.post(f"/api/jobs/{jid}/cancel", content=b"x", headers=evil)
    assert r.status_code == 403 and "origin" in r.json()["detail"].lower(), r.text
    r = c.post(f"/api/jobs/{jid}/cancel", headers={"Sec-Fetch-Site": "cross-site"})
    assert r.status_code == 403
    assert c.delete(f"/api/jobs/{jid}", headers={"Origin": "http://evil.example"}).status_code == 403
    assert c.get(f"/api/jobs/{jid}").json()["status"] == "queued"
    # no body and no custom header: a plain form post could have sent it
    assert c.post(f"/api/jobs/{jid}/cancel").status_code == 403
    r = c.post("/api/scenarios", content=json.dumps(small_scenario()), headers={"Content-Type": "text/plain"})
    assert r.status_code == 415, r.text
    # the dashboard's own requests: same origin, custom header, no body
    own = {"Origin": "http://testserver", "Sec-Fetch-Site": "same-origin", "X-Requested-With": "liaison-dashboard"}
    assert c.post(f"/api/jobs/{jid}/cancel", headers=own).json()["status"] == "cancelled"
    assert c.delete(f"/api/jobs/{jid}", headers=own).status_code == 204


def test_allowed_cross_origin_can_write(tmp_path):
    _, c = make(tmp_path, cors_origins="http://lab.example")
    with c:
        r = c.post("/api/jobs", json={"scenario": small_scenario(trials=1)}, headers={"Origin": "http://lab.example"})
        assert r.status_code == 201, r.text
        r = c.post("/api/jobs", json={"scenario": small_scenario(trials=1)}, headers={"Origin": "http://evil.example"})
        assert r.status_code == 403


# --- defect 6: deeply nested JSON ---------------------------------------------------------------------------

@pytest.mark.parametrize("path", ["/api/scenarios", "/api/jobs"])
def test_deeply_nested_json_gets_a_4xx(svc, path):
    _, c = svc
    body = b"[" * 100_000 + b"]" * 100_000
    r = c.post(path, content=body, headers=JSON_HDR)
    assert 400 <= r.status_code < 500, (r.status_code, r.text[:200])
    assert r.headers["content-type"].startswith("application/json")


# --- defect 7: stale temporary files -------------------------------------------------------------------------

KILL_DURING_WRITE = """
import os, signal
import app.storage as _st
_orig = _st.write_temp
def _write_then_die(data_dir, rel, data, tag):
    tmp = _orig(data_dir, rel, data, tag)
    os.kill(os.getpid(), signal.SIGKILL)
_st.write_temp = _write_then_die
"""


@pytest.mark.slow
def test_kill9_during_a_result_write_leaves_no_tmp_file(tmp_path):
    d = tmp_path / "data"
    run_migrate(d)
    old = d / "jobs" / "999" / "trial_0.npz.1-1-1.tmp"  # a stale one from long ago, of another job
    old.parent.mkdir(parents=True)
    old.write_bytes(b"partial")
    os.utime(old, (time.time() - 3600, time.time() - 3600))
    with TestClient(create_app(get_settings(data_dir=d))) as c:
        jid = submit(c, small_scenario(trials=2))
        w1 = start_worker(d, code=KILL_DURING_WRITE)
        assert w1.wait(timeout=60) == -signal.SIGKILL
        assert list((d / "jobs" / str(jid)).glob("*.tmp"))  # the kill left its partial file
        w2 = start_worker(d)
        try:
            wait_for(lambda: c.get(f"/api/jobs/{jid}").json()["status"] == "succeeded", timeout=60, what="job done")
        finally:
            stop(w2)
    assert not list(d.rglob("*.tmp")), list(d.rglob("*.tmp"))


# --- defect 8: cancel reaches a trial in its simulation phase --------------------------------------------------

@pytest.mark.slow
def test_cancel_reaches_the_simulation_phase(tmp_path):
    d = tmp_path / "data"
    run_migrate(d)
    sc = small_scenario(trials=1, steps=20000)
    sc["mmae"]["grids"]["J2"] = {"min": 0.03, "max": 0.03, "count": 1, "spacing": "log"}
    sc["propagator_substeps"] = 20  # the truth takes 80 substeps per step: a long simulation, no filter steps yet
    with TestClient(create_app(get_settings(data_dir=d))) as c:
        jid = submit(c, sc)
        w = start_worker(d)
        try:
            wait_for(lambda: query(d, "SELECT 1 FROM task WHERE job_id = ? AND status = 'running'", (jid,)),
                     timeout=30, what="the trial running")
            time.sleep(1.0)
            assert not query(d, "SELECT 1 FROM event WHERE job_id = ? AND type = 'step'", (jid,))  # still simulating
            hdr = {"X-Requested-With": "test"}
            assert c.post(f"/api/jobs/{jid}/cancel", headers=hdr).json()["status"] == "cancelled"
            t0 = time.monotonic()
            wait_for(lambda: not query(d, "SELECT 1 FROM task WHERE job_id = ? AND status = 'running'", (jid,)),
                     timeout=10, what="the simulating trial to stop")
            assert time.monotonic() - t0 < 5.0
        finally:
            assert stop(w) == 0


# --- defect 9: validation quality --------------------------------------------------------------------------------

def test_booleans_are_not_integers(svc):
    _, c = svc
    r = c.post("/api/jobs", json={"preset": "vesta-j2", "trials": True})
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "trials", r.text
    sc = small_scenario()
    sc["steps"] = True
    r = c.post("/api/jobs", json={"scenario": sc})
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "scenario.steps", r.text


@pytest.mark.parametrize("path", ["/api/jobs", "/api/scenarios"])
def test_malformed_json_names_the_body_not_an_offset(svc, path):
    _, c = svc
    r = c.post(path, content=b'{"preset": "vesta-j2", "trials": }', headers=JSON_HDR)
    assert r.status_code == 422
    d = r.json()["detail"][0]
    assert d["field"] == "body" and "character 33" in d["msg"], d


ABSURD = [  # (change, field named in the 422); each passed validation before and failed at run time
    (lambda s: s["ukf"].update(alpha=1e-9), "ukf.alpha"),  # ZeroDivisionError in the weights
    (lambda s: s["measurement_noise"].update(range_variance=1e-300, range_rate_variance=1e-300),
     "measurement_noise.range_variance"),  # every trial ran, then LinAlgError in the aggregation
    (lambda s: s["measurement_noise"].update(range_rate_variance=1e-300), "measurement_noise.range_rate_variance"),
]


@pytest.mark.parametrize("change,field", ABSURD)
def test_absurd_scenarios_are_refused_at_submit_naming_the_field(svc, change, field):
    _, c = svc
    sc = small_scenario(trials=1)
    change(sc)
    r = c.post("/api/jobs", json={"scenario": sc})
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["field"] == f"scenario.{field}", r.json()


def test_runtime_failures_are_told_in_words():
    """What a researcher reads when a computation fails (real exceptions from numpy and the engine)."""
    import numpy as np

    from app.lifecycle import ClaimedTask, Kind
    from app.worker.runner import describe_failure
    from liaison.estimator import DivergenceError

    task = ClaimedTask(task_id=1, job_id=1, kind=Kind.trial, trial_index=3, attempts=1, seed=0, trials=4,
                       scenario_json="{}")
    try:
        np.linalg.cholesky(-np.eye(2))
    except np.linalg.LinAlgError as exc:
        assert describe_failure(task, exc).startswith("trial 3: a covariance matrix stopped being positive definite")
    try:
        1.0 / 0.0
    except ZeroDivisionError as exc:
        assert "division by zero" in describe_failure(task, exc) and "ZeroDivisionError" not in describe_failure(task, exc)
    assert "filter diverged" in describe_failure(task, DivergenceError("all hypotheses non-finite at step 4"))
    assert describe_failure(task, RuntimeError("boom")) == "trial 3: RuntimeError: boom"


# --- defect 10: live views miss no data -----------------------------------------------------------------------------

def test_sse_of_a_short_job_carries_every_step(svc):
    settings, c = svc
    jid = submit(c, small_scenario(trials=2))
    drain(settings)
    from service_utils import parse_sse

    events = parse_sse(c.get(f"/api/jobs/{jid}/events").text)
    steps = [json.loads(e["data"]) for e in events if e["event"] == "step"]
    assert sorted((s["trial"], s["step"]) for s in steps) == [(i, k) for i in range(2) for k in range(1, 11)]


def test_job_scenario_read_model(svc):
    _, c = svc
    sc = small_scenario(name="mine", trials=1)
    jid = submit(c, sc)
    r = c.get(f"/api/jobs/{jid}/scenario")
    assert r.status_code == 200 and r.json()["name"] == "mine" and r.json()["steps"] == 10
    assert c.get("/api/jobs/98765/scenario").status_code == 404
