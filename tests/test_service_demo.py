"""`liaison serve --demo`, the README's main command, through the installed entry point."""

import subprocess
import sys
from pathlib import Path

import httpx

from service_utils import ROOT, env, free_port, stop, wait_for, _up

LIAISON = str(Path(sys.executable).parent / "liaison")


def test_serve_demo_queues_the_default_study_once(tmp_path):
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    cmd = [LIAISON, "serve", "--demo", "--port", str(port), "--data-dir", str(tmp_path), "--workers", "1"]
    proc = subprocess.Popen(cmd, env=env(), cwd=ROOT)
    try:
        wait_for(lambda: _up(url), timeout=60, what="server up")
        jobs = httpx.get(url + "/api/jobs").json()
        items = jobs["items"] if isinstance(jobs, dict) else jobs
        assert len(items) == 1 and items[0]["progress"]["trials_total"] == 20
        job = httpx.get(url + f"/api/jobs/{items[0]['id']}").json()
        wait_for(lambda: httpx.get(url + f"/api/jobs/{job['id']}").json()["progress"]["trials_done"] >= 1,
                 timeout=120, what="a demo trial done")
        assert httpx.get(url + "/").status_code == 200
    finally:
        stop(proc)
    proc = subprocess.Popen(cmd, env=env(), cwd=ROOT)  # a restart does not queue a second demo
    try:
        wait_for(lambda: _up(url), timeout=60, what="server up again")
        jobs = httpx.get(url + "/api/jobs").json()
        assert len(jobs["items"] if isinstance(jobs, dict) else jobs) == 1
    finally:
        stop(proc)
