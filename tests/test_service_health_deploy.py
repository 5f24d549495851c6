"""/api/health of a real ``serve`` process when a deployment is wrong: a data volume gone,
a Dask scheduler that does not answer. Health must say ``degraded`` naming it, promptly."""

from __future__ import annotations

import socket
import time

import pytest

from service_utils import free_port, running_server

HEALTH_BOUND_S = 10.0  # a degraded health answers within this, never hangs (the probe waits 2 s)


def timed_health(server) -> tuple[dict, float]:
    with server.client() as c:
        t0 = time.monotonic()
        r = c.get("/api/health")
        elapsed = time.monotonic() - t0
    assert r.status_code == 200, r.text
    return r.json(), elapsed


def test_health_ok_names_no_problem(tmp_path):
    with running_server(tmp_path / "data", workers=0) as server:
        health, _ = timed_health(server)
    assert health["status"] == "ok" and health["problems"] == [] and health["dask"] is None, health


def test_missing_data_volume_is_degraded_naming_the_database(tmp_path):
    """The volume's directory replaced by an empty one (as when a volume is not mounted):
    health says so, and does not create an empty database in its place."""
    data = tmp_path / "data"
    with running_server(data, workers=0) as server:
        assert timed_health(server)[0]["status"] == "ok"
        data.rename(tmp_path / "data-gone")
        data.mkdir()
        health, elapsed = timed_health(server)
        assert health["status"] == "degraded", health
        assert any(str(data / "liaison.sqlite") in p and "volume" in p for p in health["problems"]), health
        assert health["database"] != "ok"
        assert not (data / "liaison.sqlite").exists()  # health created no empty database
        assert elapsed < HEALTH_BOUND_S
        data.rmdir()  # no directory at all
        health, elapsed = timed_health(server)
        assert health["status"] == "degraded" and "missing" in health["database"], health
        assert health["storage"]["ok"] is False and elapsed < HEALTH_BOUND_S
        assert not data.exists()


@pytest.mark.parametrize("address", [
    "tcp://127.0.0.1:{closed}",           # nothing listens
    "tcp://no-such-scheduler.invalid:8786",  # a name that does not resolve
    "not-an-address",                       # no port
])
def test_bad_dask_scheduler_is_degraded_naming_it(tmp_path, address):
    address = address.format(closed=free_port())
    with running_server(tmp_path / "data", workers=0, LIAISON_DASK_SCHEDULER=address) as server:
        health, elapsed = timed_health(server)
    assert health["status"] == "degraded", health
    assert health["dask"]["ok"] is False and health["dask"]["address"] == address
    assert any(f"LIAISON_DASK_SCHEDULER={address}" in p for p in health["problems"]), health
    assert elapsed < HEALTH_BOUND_S


def test_dask_scheduler_that_answers_is_ok(tmp_path):
    """A port that accepts connections (the probe checks reachability, not the cluster)."""
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        address = f"tcp://127.0.0.1:{listener.getsockname()[1]}"
        with running_server(tmp_path / "data", workers=0, LIAISON_DASK_SCHEDULER=address) as server:
            health, _ = timed_health(server)
    assert health["status"] == "ok" and health["dask"] == {"ok": True, "address": address, "error": None}, health
