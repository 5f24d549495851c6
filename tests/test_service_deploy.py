"""Every command of docker-compose.yml, run without Docker against a temp data dir."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import httpx
import pytest
import yaml

from service_utils import ROOT, env, free_port, job_status, stop, wait_for

pytestmark = pytest.mark.slow
BIN = Path(sys.executable).parent
COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def command(service: str, **subs) -> list[str]:
    """The service's compose command, with the executable from this venv and values substituted."""
    cmd = list(COMPOSE["services"][service]["command"])
    exe = sys.executable if cmd[0] == "python" else str(BIN / cmd[0])
    return [exe] + [subs.get(a, a) for a in cmd[1:]]


def compose_env(service: str, data_dir: Path, **extra) -> dict:
    spec = COMPOSE["services"][service].get("environment", {})
    e = {k: str(v) for k, v in spec.items() if not str(v).startswith("${")}
    e.update(LIAISON_DATA_DIR=str(data_dir), **extra)
    return env(**e)


def test_compose_file_shape():
    s = COMPOSE["services"]
    assert {"migrate", "api", "worker"} <= set(s)
    vol = "liaison-data:/data"
    assert all(vol in s[k]["volumes"] for k in ("migrate", "api", "worker"))
    assert s["api"]["depends_on"]["migrate"]["condition"] == "service_completed_successfully"
    assert s["api"]["ports"] == ["127.0.0.1:${LIAISON_PORT:-8000}:8000"]  # the loopback only
    assert all(v.get("profiles") == ["dask"] for k, v in s.items() if k.startswith("dask"))
    assert s["dask-dispatcher"]["environment"]["LIAISON_DASK_SCHEDULER"].startswith("tcp://")
    assert (ROOT / "Dockerfile").read_text().startswith("# liaison")


def test_migrate_api_and_scaled_workers(tmp_path):
    d = tmp_path / "data"
    subprocess.run(command("migrate"), env=compose_env("migrate", d), check=True, cwd=tmp_path, timeout=120)
    assert (d / "liaison.sqlite").is_file()
    port = str(free_port())
    api = subprocess.Popen(command("api", **{"0.0.0.0": "127.0.0.1", "8000": port}), env=compose_env("api", d),
                           cwd=tmp_path)
    workers = [subprocess.Popen(command("worker"), env=compose_env("worker", d), cwd=tmp_path) for _ in range(2)]
    url = f"http://127.0.0.1:{port}"
    try:
        wait_for(lambda: _ok(url), timeout=60, what="api up")
        ids = [httpx.post(f"{url}/api/jobs", json={"preset": "vesta-j2", "trials": 2, "seed": s}).json()["id"]
               for s in (7, 8)]
        wait_for(lambda: all(job_status(d, i) == "succeeded" for i in ids), timeout=90, what="jobs done")
        workers_used = httpx.get(f"{url}/api/jobs/{ids[0]}/trials").json()
        assert all(t["status"] == "succeeded" for t in workers_used)
    finally:
        for p in workers + [api]:
            assert stop(p) == 0


def test_dask_profile_commands(tmp_path):
    d = tmp_path / "data"
    subprocess.run(command("migrate"), env=compose_env("migrate", d), check=True, cwd=tmp_path, timeout=120)
    port = str(free_port())
    sched = subprocess.Popen(command("dask-scheduler", **{"0.0.0.0": "127.0.0.1", "8786": port, ":8787": ":0"}),
                             env=env(), cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    address = f"tcp://127.0.0.1:{port}"
    dworkers = subprocess.Popen(command("dask-worker", **{"tcp://dask-scheduler:8786": address}), env=env(),
                                cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    dispatcher = None
    try:
        from fastapi.testclient import TestClient

        from app.core.config import get_settings
        from app.main import create_app

        with TestClient(create_app(get_settings(data_dir=d))) as c:
            jid = c.post("/api/jobs", json={"preset": "vesta-j2", "trials": 3, "seed": 7}).json()["id"]
            dispatcher = subprocess.Popen(command("dask-dispatcher"), cwd=tmp_path,
                                          env=compose_env("dask-dispatcher", d, LIAISON_DASK_SCHEDULER=address))
            wait_for(lambda: job_status(d, jid) == "succeeded", timeout=120, what="job on the dask profile")
            assert c.get(f"/api/jobs/{jid}/results").json()["summary"]["n_trials"] == 3
    finally:
        for p in [dispatcher, dworkers, sched]:
            if p is not None:
                stop(p)


def _ok(url: str) -> bool:
    try:
        return httpx.get(url + "/api/health", timeout=2).status_code == 200
    except httpx.HTTPError:
        return False
