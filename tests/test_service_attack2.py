"""Issue 26: the second attack's findings, one test each (real SQLite file, real worker code
and processes, the real HTTP stack through httpx)."""

from __future__ import annotations

import io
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
from app.lifecycle import ClaimedTask, Kind
from app.worker.runner import Worker, describe_failure
from liaison import budgets
from liaison.scenario import Scenario
from service_utils import query, run_migrate, running_server, small_scenario, start_worker, stop, wait_for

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


def test_a_jobs_aggregation_is_held_to_the_memory_budget(svc):
    # 5,000 trials x 201 steps: 0.8 GB stored (under 2 GiB) but every trial in memory at once to aggregate
    # (about 8 kB a trial-step measured: 8 GB); before, accepted
    _, c = svc
    r = c.post("/api/jobs", json={"scenario": small_scenario(trials=5000, steps=200)})
    assert r.status_code == 422, r.text
    d = r.json()["detail"][0]
    assert d["field"] == "trials" and "aggregating" in d["msg"] and "GiB" in d["msg"], d
    assert c.post("/api/jobs", json={"scenario": small_scenario(trials=500, steps=200)}).status_code == 201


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


def _tree_cpu_seconds(pid: int) -> float:
    """CPU seconds (user + system) of process ``pid`` and its descendants, the reaped ones included."""
    import psutil

    root = psutil.Process(pid)
    total = 0.0
    for p in [root, *root.children(recursive=True)]:
        try:
            t = p.cpu_times()
        except psutil.NoSuchProcess:
            continue
        total += t.user + t.system + t.children_user + t.children_system
    return total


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
            cpu0 = _tree_cpu_seconds(w.pid)
            assert c.post(f"/api/studies/{st['id']}/cancel").status_code == 200
            t0 = time.monotonic()
            wait_for(lambda: not query(d, "SELECT 1 FROM task WHERE job_id = ? AND status = 'running'", (job_id,)),
                     timeout=30, period=0.05, what="the bound to stop")
            wall, cpu = time.monotonic() - t0, _tree_cpu_seconds(w.pid) - cpu0
            # "within a second" of the worker's own work: its CPU time from the cancel to the stop,
            # which a loaded machine does not stretch (the wall clock there: 1.45 s at load 15)
            assert cpu < 1.0, f"the worker computed {cpu:.2f} CPU-s after the cancel ({wall:.2f} s of wall)"
            assert wall < 10.0, f"{wall:.2f} s of wall"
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


def test_cancel_reaches_a_trials_smoother_phase(monkeypatch):
    import liaison.montecarlo as mc

    sc = Scenario.model_validate(small_scenario(steps=40, count=12, trials=1))  # smoother on (the default)
    seen = []
    mc.run_trial(sc, 0, on_step=seen.append)
    last = seen[-1]["step"]
    seen.clear()
    bound_started = []
    real_bound = mc.trial_bound
    monkeypatch.setattr(mc, "trial_bound", lambda *a, **k: bound_started.append(1) or real_bound(*a, **k))
    with pytest.raises(mc.Cancelled):  # True once the filter's last step is out
        mc.run_trial(sc, 0, on_step=seen.append, should_stop=lambda: bool(seen) and seen[-1]["step"] == last)
    assert not bound_started  # stopped in the smoother, before the bound began


# --- finding 2: study reads and writes scale with the cell count -------------------------------------

class Statements:
    """Counts the SQL statements the app's engine runs (an ``executemany`` counts once)."""

    def __init__(self, engine):
        self.engine, self.n = engine, 0

    def _count(self, *args):
        self.n += 1

    def __enter__(self):
        from sqlalchemy import event

        event.listen(self.engine, "before_cursor_execute", self._count)
        return self

    def __exit__(self, *exc):
        from sqlalchemy import event

        event.remove(self.engine, "before_cursor_execute", self._count)


def _sized(cells: int) -> dict:
    """A bounds study of ``cells`` cells (over 1000: two axes, ``cells`` a multiple of 50)."""
    if cells <= 1000:
        return bounds_study(steps=10, trials=1, axes=[{"path": "orbits.1.i", "start": 10, "stop": 170, "count": cells}])
    return bounds_study(steps=10, trials=1, axes=[{"path": "orbits.0.i", "start": 10, "stop": 170, "count": 50},
                                                  {"path": "orbits.1.i", "start": 10, "stop": 170, "count": cells // 50}])


def test_study_create_list_and_cancel_cost_the_same_statements_for_10_or_1000_cells(svc):
    _, c = svc
    engine = c.app.state.engine
    cost = {}
    for cells in (10, 1000):
        with Statements(engine) as create:
            st = c.post("/api/studies", json=_sized(cells))
        assert st.status_code == 201, st.text
        with Statements(engine) as listing:
            assert c.get("/api/studies?limit=1").status_code == 200  # one study: the newest
        with Statements(engine) as cancel:
            r = c.post(f"/api/studies/{st.json()['id']}/cancel")
        assert r.status_code == 200 and r.json()["status"] == "cancelled", r.text
        assert {x["status"] for x in r.json()["cells"]} == {"cancelled"}
        cost[cells] = (create.n, listing.n, cancel.n)
    assert cost[10] == cost[1000], cost  # before: about 5 statements a cell to create, 6 to cancel
    ids = [x[0] for x in query(c.app.state.settings.data_dir, "SELECT id FROM job ORDER BY id")]
    assert ids == list(range(1, 1011))  # bulk-inserted ids follow on
    events = query(c.app.state.settings.data_dir, "SELECT type, COUNT(*) FROM event GROUP BY type")
    assert dict(events) == {"progress": 2 * 1010, "status": 1010}  # each job's queued and cancelled events


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (Linux /proc)."""
    import os

    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_idle_study_streams_cost_the_server_almost_nothing(tmp_path):
    # 20 clients watching a 2,000-cell study that does not change: before, each client re-read every
    # cell at every poll (measured: 1.9 s of CPU in 3 s; now 0.18 s); now they share one poll
    # that reads only what changed
    d = tmp_path / "data"
    run_migrate(d)
    with running_server(d, workers=0, LIAISON_SSE_POLL_S="0.1") as server, server.client() as c:
        r = c.post("/api/studies", json=_sized(2000))
        assert r.status_code == 201, r.text
        st = r.json()
        ready = []

        def watch():
            with httpx.stream("GET", f"{server.url}/api/studies/{st['id']}/events", timeout=60) as resp:
                cells = 0
                for line in resp.iter_lines():  # then stays connected, idle
                    cells += line.startswith("event: cell")
                    if line.startswith("event: progress"):
                        ready.append(cells)

        for _ in range(20):
            threading.Thread(target=watch, daemon=True).start()
        wait_for(lambda: len(ready) == 20, timeout=60, what="20 clients with the study's cells")
        assert ready == [2000] * 20
        time.sleep(0.5)
        cpu0 = _cpu_s(server.proc.pid)
        time.sleep(3.0)
        used = _cpu_s(server.proc.pid) - cpu0
        assert used < 0.6, f"the server used {used:.2f} s of CPU in 3 s for 20 idle study streams"
        assert httpx.get(f"{server.url}/api/health", timeout=5).status_code == 200


def test_a_study_is_final_only_when_every_cell_has_ended(svc):
    settings, c = svc
    st = c.post("/api/studies", json=_sized(3)).json()
    a, b = st["cells"][0]["job_id"], st["cells"][1]["job_id"]
    # finding 9: deleting a cell's job would leave the study half-cancelled; it is refused
    r = c.delete(f"/api/jobs/{a}")
    assert r.status_code == 409 and f"study {st['id']}" in r.json()["detail"], r.text
    assert c.post(f"/api/jobs/{b}/cancel").status_code == 200  # one cell cancelled alone
    assert c.get(f"/api/studies/{st['id']}").json()["status"] == "running"  # the others still queued
    assert c.get("/api/studies").json()["items"][0]["status"] == "running"
    r = c.post(f"/api/studies/{st['id']}/cancel")
    assert r.status_code == 200 and r.json()["status"] == "cancelled", r.text
    assert c.delete(f"/api/studies/{st['id']}").status_code == 204


# --- finding 7: keep-alive on a queued job's SSE -------------------------------------------------------

def test_idle_streams_get_keepalive_comments(tmp_path):
    d = tmp_path / "data"
    run_migrate(d)
    with running_server(d, workers=0, LIAISON_SSE_KEEPALIVE_S="1") as server, server.client() as c:
        job = c.post("/api/jobs", json={"scenario": small_scenario(trials=1)}).json()  # no workers: stays queued
        st = c.post("/api/studies", json=_sized(2)).json()
        for path in (f"/api/jobs/{job['id']}/events", f"/api/studies/{st['id']}/events"):
            pings, t0 = 0, time.monotonic()
            with httpx.stream("GET", server.url + path, timeout=10) as r:
                for line in r.iter_lines():
                    pings += line.startswith(":")
                    if time.monotonic() - t0 > 3.6:
                        break
            assert pings >= 2, (path, pings)  # before: none after the first event, ever


# --- findings 3 and 4: canonical axis paths, values normalised to the field's type ------------------

def _mc_study(axes):
    return {"name": "p", "base": small_scenario(steps=8, count=12), "axes": axes, "trials": 1, "seed": 1}


@pytest.mark.parametrize("axes, field, words", [
    ([{"path": "orbits.1.i", "values": [60]}, {"path": "orbits.01.i", "values": [90]}], "axes.1.path", "leading zeros"),
    ([{"path": "orbits.01.i", "values": [60, 90]}], "axes.0.path", "'orbits.01.i' is not canonical"),
    ([{"path": "orbits.\u00b9.i", "values": [60, 90]}], "axes.0.path", "ASCII digits"),  # was a 500 (int('¹'))
    ([{"path": "orbits.\u0661.i", "values": [60, 90]}], "axes.0.path", "ASCII digits"),  # was a 201, then a 500
    ([{"path": "orbits..i", "values": [60, 90]}], "axes.0.path", "neither a list index"),
    ([{"path": "orbits.1.i", "values": [60]}, {"path": "orbits.1.i", "values": [90]}], "axes.1.path", "given twice"),
    ([{"path": "orbits.1.i", "values": [90, 90.0]}], "axes.0.values", "both 90.0"),
    ([{"path": "orbits.1.i", "values": [True, 1, 1.0]}], "axes.0.values", "both 1.0"),
    ([{"path": "orbits.1.i", "values": ["90", 90]}], "axes.0.values", "both 90.0"),
    ([{"path": "steps", "values": [20, 20.0]}], "axes.0.values", "both 20"),
])
def test_axis_paths_are_canonical_and_values_distinct_after_normalising(svc, axes, field, words):
    _, c = svc
    r = c.post("/api/studies", json=_mc_study(axes))
    assert r.status_code == 422, r.text
    d = r.json()["detail"][0]
    assert d["field"] == field and words in d["msg"], d
    assert c.get("/api/studies").json()["total"] == 0


def test_axis_values_take_the_fields_type(svc):
    settings, c = svc
    r = c.post("/api/studies", json=_mc_study([{"path": "orbits.1.i", "values": [60, "90"]},
                                              {"path": "steps", "values": [8, 10.0]}]))
    assert r.status_code == 201, r.text
    st = r.json()
    assert st["axes"][0]["values"] == [60.0, 90.0] and [type(v) for v in st["axes"][1]["values"]] == [int, int]
    assert c.get(f"/api/studies/{st['id']}/results.nc").status_code == 200


# --- finding 10: absurd scenarios refused at submit, naming the field ---------------------------------

@pytest.mark.parametrize("change, field", [
    (lambda s: s["process_noise"].update(spectral_density=1e300), "process_noise.spectral_density"),
    (lambda s: s["body"].update(J2=1e300), "body.J2"),
    (lambda s: s["body"].update(J3=-1e300), "body.J3"),
])
def test_absurd_noise_and_field_are_422(svc, change, field):
    _, c = svc
    sc = small_scenario(trials=1)
    change(sc)
    r = c.post("/api/jobs", json={"scenario": sc})
    assert r.status_code == 422, r.text  # before: 201, then "trial 0: ValueError: measurements: NaN ..."
    assert r.json()["detail"][0]["field"] == f"scenario.{field}", r.json()


# --- finding 11: NUL bytes in names ---------------------------------------------------------------------

@pytest.mark.parametrize("where", ["name", "description", "body.name", "study"])
def test_control_characters_in_names_are_422(svc, where):
    _, c = svc
    sc = small_scenario(trials=1)
    if where == "study":
        r = c.post("/api/studies", json={**_mc_study([{"path": "orbits.1.i", "values": [60]}]), "name": "a\x00b"})
        field = "name"
    else:
        target, key = (sc["body"], "name") if where == "body.name" else (sc, where)
        target[key] = "evil\x00name"
        r = c.post("/api/jobs", json={"scenario": sc})
        field = f"scenario.{where}"
    assert r.status_code == 422, r.text
    d = r.json()["detail"][0]
    assert d["field"] == field and "control character" in d["msg"], d
    sc = small_scenario(trials=1)
    sc["description"] = "two lines\nand a\ttab"  # plain text still fine
    assert c.post("/api/jobs", json={"scenario": sc}).status_code == 201


# --- finding 5: writes under DNS rebinding ---------------------------------------------------------------

def test_writes_need_a_host_of_this_server_or_the_token(tmp_path):
    d = tmp_path / "data"
    run_migrate(d)
    with running_server(d, workers=0) as server, server.client() as c:
        port = server.port
        job = c.post("/api/jobs", json={"scenario": small_scenario(trials=1)}).json()
        evil = {"Host": f"evil.example:{port}", "Origin": f"http://evil.example:{port}", "X-Requested-With": "x"}
        r = httpx.post(f"{server.url}/api/jobs/{job['id']}/cancel", headers=evil)
        assert r.status_code == 403 and "evil.example" in r.json()["detail"], r.text  # before: 200, cancelled
        assert c.get(f"/api/jobs/{job['id']}").json()["status"] == "queued"
        assert httpx.get(f"{server.url}/api/health", headers={"Host": f"evil.example:{port}"}).status_code == 200
        for host in (f"127.0.0.1:{port}", f"localhost:{port}", "localhost:9999"):
            ok = {"Host": host, "Origin": f"http://{host}", "X-Requested-With": "x"}
            assert httpx.post(f"{server.url}/api/jobs/{job['id']}/cancel", headers=ok).status_code in (200, 409)
    with running_server(d, workers=0, LIAISON_ALLOWED_HOSTS="liaison.lab, other.lab") as server:
        job = httpx.post(f"{server.url}/api/jobs", json={"scenario": small_scenario(trials=1)},
                         headers={"Host": f"liaison.lab:{server.port}"})
        assert job.status_code == 201, job.text
        r = httpx.post(f"{server.url}/api/jobs", json={"scenario": small_scenario(trials=1)},
                       headers={"Host": "evil.example"})
        assert r.status_code == 403
    with running_server(d, workers=0, LIAISON_API_TOKEN="s3cret") as server:
        evil = {"Host": f"evil.example:{server.port}", "Origin": f"http://evil.example:{server.port}"}
        r = httpx.post(f"{server.url}/api/jobs", json={"scenario": small_scenario(trials=1)}, headers=evil)
        assert r.status_code == 401  # with a token, the token decides
        r = httpx.post(f"{server.url}/api/jobs", json={"scenario": small_scenario(trials=1)},
                       headers={**evil, "Authorization": "Bearer s3cret"})
        assert r.status_code == 201, r.text


# --- finding 6: a damaged trial file and results.npz ----------------------------------------------------

def test_a_damaged_trial_file_is_a_410_before_any_byte_of_results_npz(svc):
    settings, c = svc
    job = c.post("/api/jobs", json={"scenario": small_scenario(trials=3)}).json()
    Worker(settings).run(idle_exit=True)
    r = c.get(f"/api/jobs/{job['id']}/results.npz")
    assert r.status_code == 200 and len(zipfile.ZipFile(io.BytesIO(r.content)).namelist()) > 0
    (rel,) = query(settings.data_dir, "SELECT npz_path FROM task WHERE job_id = ? AND trial_index = 2", (job["id"],))[0]
    path = settings.data_dir / rel
    path.write_bytes(path.read_bytes()[:-10] + b"0123456789")  # damaged in place, same size
    for suffix in ("results.npz", "results.nc"):
        r = c.get(f"/api/jobs/{job['id']}/{suffix}")
        assert r.status_code == 410 and "trial 2" in r.text or "sha256" in r.text, (suffix, r.status_code, r.text[:200])
