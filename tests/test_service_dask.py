"""Scale-out: trials on a real ``distributed.LocalCluster`` equal the local executor's."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.core.config import get_settings
from app.executors import DaskExecutor, LocalExecutor
from app.main import create_app
from app.migrate import upgrade
from app.worker.runner import Worker
from service_utils import query

pytestmark = pytest.mark.slow
distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  host="127.0.0.1", memory_limit="1GiB") as c:
        yield c


def run_job(data_dir, executor, body):
    settings = get_settings(data_dir=data_dir, poll_s=0.05, flush_s=0.05)
    upgrade(settings)
    with TestClient(create_app(settings)) as c:
        jid = c.post("/api/jobs", json=body).json()["id"]
        Worker(settings, executor=executor).run(idle_exit=True)
        assert c.get(f"/api/jobs/{jid}").json()["status"] == "succeeded"
        results = c.get(f"/api/jobs/{jid}/results").json()
    hashes = query(data_dir, "SELECT trial_index, npz_sha256 FROM task WHERE kind = 'trial' ORDER BY trial_index")
    return results, hashes


def test_dask_results_equal_local(tmp_path, cluster):
    body = {"preset": "vesta-j2", "trials": 4, "seed": 7}
    local, local_hashes = run_job(tmp_path / "local", LocalExecutor(), body)
    dask_exec = DaskExecutor(cluster.scheduler_address)
    assert dask_exec.slots == 2  # one claim loop per cluster thread
    remote, remote_hashes = run_job(tmp_path / "dask", dask_exec, body)
    assert remote == local
    assert remote_hashes == local_hashes  # the stored .npz files are byte-identical


def test_dask_cancel_and_remote_error(tmp_path, cluster):
    from liaison.montecarlo import Cancelled
    from liaison.catalog import get_preset

    ex = DaskExecutor(cluster.scheduler_address)
    try:
        with pytest.raises(Cancelled):
            ex.run(get_preset("vesta-j2"), 0, 1, should_stop=lambda: True)
        bad = get_preset("vesta-j2")
        with pytest.raises(Exception):
            ex.run(bad, -1, 1)  # a negative trial index fails remotely; the error comes back
    finally:
        ex.close()


def test_dask_streams_live_step_events(cluster):
    from liaison.catalog import get_preset

    ex = DaskExecutor(cluster.scheduler_address)
    events = []
    try:
        tr = ex.run(get_preset("vesta-j2"), 0, 1, on_step=events.append)
    finally:
        ex.close()
    assert [e["step"] for e in events] == list(range(1, 101))  # every step, in order
    assert all(e["trial"] == 0 for e in events)
    assert events[-1]["J"] == tr.J_est[-1].tolist()
    k = tr.handover_step  # Psi is null in the events (NaN in the arrays) after the hand-over
    assert [e["psi"] for e in events[:k]] == tr.psi[1:k + 1].tolist()
    assert all(e["psi"] is None for e in events[k:]) and np.all(np.isnan(tr.psi[k + 1:]))
