"""Issue 26: the second attack's findings, one test each (real SQLite file, real worker code
and processes, the real HTTP stack through httpx)."""

from __future__ import annotations

import io
import json
import threading
import time
import tracemalloc
import zipfile

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.core.config import get_settings
from app.main import create_app
from app.migrate import upgrade
from app.worker.runner import Worker, describe_failure
from app.lifecycle import ClaimedTask, Kind
from liaison import budgets
from liaison.scenario import Scenario
from service_utils import parse_sse, query, run_migrate, running_server, small_scenario, start_worker, stop, wait_for

HDR = {"X-Requested-With": "tests"}


def make(tmp_path, **overrides):
    settings = get_settings(data_dir=tmp_path / "data", lease_s=5, poll_s=0.05, flush_s=0.05, **overrides)
    upgrade(settings)
    return settings, TestClient(create_app(settings), headers=HDR)


@pytest.fixture
def svc(tmp_path):
    settings, client = make(tmp_path)
    with client:
        yield settings, client


def bounds_study(steps=1000, trials=2600, axes=None, **kw):
    base = small_scenario(steps=steps, count=12)
    return {"name": "b", "base": base, "mode": "bounds", "trials": trials, "seed": 1,
            "axes": axes or [{"path": "orbits.1.i", "values": [90]}], **kw}


# --- finding 1: bounds studies skip the memory and total budgets ------------------------------------

def test_bounds_cells_are_held_to_the_memory_budget(tmp_path):
    # 1000 steps: about 5 MB a trial for the bound, 51 trials a batch: ~300 MB, over a 128 MiB budget
    settings, c = make(tmp_path, budget_memory_bytes=128 * 2**20)
    with c:
        r = c.post("/api/studies", json=bounds_study())
        assert r.status_code == 422, r.text
        d = r.json()["detail"][0]
        assert d["field"] == "cells.0.steps" and "bound" in d["msg"] and "memory" in d["msg"], d
        assert c.post("/api/studies", json=bounds_study(steps=100, trials=20)).status_code == 201


def test_bounds_total_work_counts_against_the_budget(tmp_path):
    settings, c = make(tmp_path, budget_work=10_000_000)
    with c:
        axes = [{"path": "orbits.1.i", "start": 60, "stop": 120, "count": 20}]
        r = c.post("/api/studies", json=bounds_study(steps=1000, trials=1000, axes=axes))
        assert r.status_code == 422, r.text
        assert r.json()["detail"][0]["field"] == "trials" and "study too large" in r.json()["detail"][0]["msg"]


def test_the_bound_runs_in_batches_of_bounded_memory_and_the_same_numbers(monkeypatch):
    from liaison.crlb import bound_from_fisher, fisher_information
    from liaison.study import cell_bounds, trial_anomalies

    sc = Scenario.model_validate(small_scenario(steps=300, count=12))
    n = 24
    whole = fisher_information(sc, trial_anomalies(sc, n, 5))
    expected = np.array([np.sqrt(np.diag(bound_from_fisher(F)[0])[12:]) for F in whole])
    monkeypatch.setattr(budgets, "BOUND_BATCH_B", 8 * 2**20)
    assert budgets.bound_batch(sc) < n
    tracemalloc.start()
    got = cell_bounds(sc, n, 5)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    est = budgets.estimated_bound_resources(sc, n)["memory_bytes"] - budgets.MEMORY_BASE_B
    assert peak <= est, (peak, est)  # one batch, not all 24 trials at once
    np.testing.assert_allclose(got, expected, rtol=1e-9)


def test_out_of_memory_is_told_in_words():
    task = ClaimedTask(1, 1, Kind.bound, -1, 1, 0, 0, "{}")
    msg = describe_failure(task, MemoryError("Unable to allocate 3.49 GiB for an array"))
    assert msg.startswith("bound: out of memory") and "LIAISON_BUDGET_MEMORY_BYTES" in msg, msg


@pytest.mark.slow
def test_cancel_stops_a_running_bound_cell_within_a_second(tmp_path):
    d = tmp_path / "data"
    run_migrate(d)
    with TestClient(create_app(get_settings(data_dir=d)), headers=HDR) as c:
        st = c.post("/api/studies", json=bounds_study(steps=1000, trials=2000)).json()  # about a minute of bound
        job_id = st["cells"][0]["job_id"]
        w = start_worker(d)
        try:
            wait_for(lambda: query(d, "SELECT 1 FROM task WHERE job_id = ? AND status = 'running'", (job_id,)),
                     timeout=60, what="the bound running")
            time.sleep(1.5)
            assert c.post(f"/api/studies/{st['id']}/cancel").status_code == 200
            t0 = time.monotonic()
            wait_for(lambda: not query(d, "SELECT 1 FROM task WHERE job_id = ? AND status = 'running'", (job_id,)),
                     timeout=30, period=0.05, what="the bound to stop")
            assert time.monotonic() - t0 < 1.0
        finally:
            assert stop(w) == 0


# --- finding 8: cancel after the last filter step (the bound phase) ----------------------------------

def test_cancel_reaches_a_trials_bound_phase():
    from liaison.montecarlo import Cancelled, run_trial

    d = small_scenario(steps=40, count=12, trials=1)
    d["estimator"]["smoother"] = False  # after the last filter step only the bound is left
    sc = Scenario.model_validate(d)
    seen = []
    run_trial(sc, 0, on_step=seen.append)
    last = seen[-1]["step"]
    asked = []

    def should_stop():
        asked.append(bool(seen) and seen[-1]["step"] == last)
        return asked[-1]

    seen.clear()
    with pytest.raises(Cancelled, match="bound"):
        run_trial(sc, 0, on_step=seen.append, should_stop=should_stop)


@pytest.mark.xfail(strict=False, reason="smoother cancel: lead")
def test_cancel_reaches_a_trials_smoother_phase():
    from liaison.crlb import trial_bound
    from liaison.montecarlo import Cancelled, run_trial

    sc = Scenario.model_validate(small_scenario(steps=40, count=12, trials=1))
    seen = []
    run_trial(sc, 0, on_step=seen.append)
    last = seen[-1]["step"]
    seen.clear()
    calls = []

    def should_stop():  # True once the filter's last step is out; the smoother must poll before the bound
        calls.append(time.perf_counter())
        return bool(seen) and seen[-1]["step"] == last

    import liaison.montecarlo as mc
    polled_bound = []
    orig = mc.trial_bound
    try:
        mc.trial_bound = lambda *a, **k: polled_bound.append(1) or orig(*a, **k)
        with pytest.raises(Cancelled):
            run_trial(sc, 0, on_step=seen.append, should_stop=should_stop)
    finally:
        mc.trial_bound = orig
    assert not polled_bound and trial_bound  # stopped in the smoother, before the bound started
