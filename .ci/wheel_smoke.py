"""Smoke test of the wheel as a user gets it (run by .ci/run; needs httpx and build).

1. build the wheel from this checkout;
2. install it into a fresh venv outside the checkout (no extras);
3. from an empty folder there: ``python -m app.cli migrate`` (compose's one-shot service),
   ``liaison serve --workers 0`` and one ``liaison worker``
   (so the job succeeds only if the worker joined the server's database);
4. over HTTP: the dashboard page, a static asset, plotly.js, the offline /docs assets;
   a small job, until it succeeds; its results.nc, opened with plain xarray.

Usage: python .ci/wheel_smoke.py [--keep DIR]. Exits non-zero with a message on failure.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent
JOB = {"preset": "vesta-j2", "trials": 2, "seed": 5}
SMALL = {"steps": 8, "count": 12}  # a job of a few seconds


def step(msg: str) -> None:
    print(f"[wheel-smoke {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def run(cmd, **kw) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if proc.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return proc


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait(pred, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            value = pred()
        except httpx.HTTPError:
            value = None
        if value:
            return value
        time.sleep(0.3)
    sys.exit(f"timed out after {timeout:.0f} s waiting for {what}")


def build_wheel(out: Path) -> Path:
    run([sys.executable, "-m", "build", "--wheel", "--outdir", str(out), str(ROOT)])
    wheels = sorted(out.glob("liaison-*.whl"))
    if len(wheels) != 1:
        sys.exit(f"expected one wheel in {out}, found {wheels}")
    return wheels[0]


def install(wheel: Path, venv: Path) -> Path:
    run([sys.executable, "-m", "venv", str(venv)])
    run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", str(wheel)])
    return venv / "bin" / "liaison"


def small_job(client: httpx.Client) -> dict:
    scenario = client.get(f"/api/presets/{JOB['preset']}").raise_for_status().json()
    scenario = scenario.get("scenario", scenario)
    scenario.update(steps=SMALL["steps"], trials=JOB["trials"], seed=JOB["seed"], name="wheel-smoke")
    scenario["mmae"]["grids"]["J2"]["count"] = SMALL["count"]
    return {"scenario": scenario}


def check_service(base: str, data_dir: Path) -> None:
    with httpx.Client(base_url=base, timeout=30) as c:
        page = c.get("/")
        assert page.status_code == 200 and "<html" in page.text.lower(), f"/ -> {page.status_code}"
        for asset in ("/static/job.js", "/static/style.css", "/static/vendor/plotly.min.js",
                      "/docs-assets/swagger-ui-bundle.js"):
            r = c.get(asset)
            assert r.status_code == 200 and len(r.content) > 1000, f"{asset} -> {r.status_code}, {len(r.content)} bytes"
        docs = c.get("/docs").text
        assert "/docs-assets/swagger-ui-bundle.js" in docs and "cdn" not in docs.lower(), "/docs is not offline"
        r = c.post("/api/jobs", json=small_job(c))
        assert r.status_code == 201, f"POST /api/jobs -> {r.status_code} {r.text[:500]}"
        job_id = r.json()["id"]
        step(f"job {job_id} queued")
        job = wait(lambda: (j := c.get(f"/api/jobs/{job_id}").json())["status"] in ("succeeded", "failed", "cancelled")
                   and j, 300, f"job {job_id} to finish")
        assert job["status"] == "succeeded", f"job {job_id} {job['status']}: {job.get('error')}"
        results = c.get(f"/api/jobs/{job_id}/results").json()
        nc = c.get(f"/api/jobs/{job_id}/results.nc")
        assert nc.status_code == 200, f"results.nc -> {nc.status_code}"
    path = data_dir.parent / "results.nc"
    path.write_bytes(nc.content)
    import numpy as np
    import xarray as xr

    with xr.open_dataset(path) as ds:
        assert ds.sizes["trial"] == JOB["trials"] and ds.sizes["step"] == SMALL["steps"] + 1, dict(ds.sizes)
        final = [t["J_final"] for t in results["trials"]]
        assert np.array_equal(ds["J_final"].values, np.array(final)), "results.nc J_final differs from JSON"
        onboard = [t["stages"].get("handover", t["stages"]["bank"])["J"] for t in results["trials"]]  # the filter's last step
        assert np.array_equal(ds["J_est"].isel(step=-1).values, np.array(onboard)), "results.nc J_est differs from JSON"
    step(f"job {job_id} succeeded; results.nc holds the JSON's numbers")


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", type=Path, help="work in this folder and keep it (default: a temporary one)")
    args = ap.parse_args()
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="liaison-wheel-") as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        wheel = build_wheel(work / "dist")
        step(f"built {wheel.name} ({wheel.stat().st_size // 1024} KiB)")
        liaison = install(wheel, work / "venv")
        step(f"installed into {work / 'venv'}")
        site = run([str(work / "venv" / "bin" / "python"), "-c", "import app, liaison; print(app.__file__)"],
                   cwd=work).stdout.strip()
        assert str(ROOT) not in site, f"the venv imports the checkout: {site}"
        cwd = work / "elsewhere"
        cwd.mkdir(exist_ok=True)
        port = free_port()
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "LIAISON_DATA_DIR")}
        env.update(LIAISON_LEASE_S="5", LIAISON_POLL_S="0.2", LIAISON_LOG_LEVEL="WARNING")
        # docker-compose's one-shot `migrate` service, then `liaison serve` (which finds the schema at head)
        run([str(work / "venv" / "bin" / "python"), "-m", "app.cli", "migrate"], cwd=cwd, env=env)
        step("python -m app.cli migrate applied the packaged migrations")
        serve = subprocess.Popen([str(liaison), "serve", "--port", str(port), "--workers", "0"], cwd=cwd, env=env)
        worker = None
        try:
            base = f"http://127.0.0.1:{port}"
            wait(lambda: httpx.get(base + "/api/health", timeout=2).status_code == 200, 120, "liaison serve")
            step("liaison serve is up (migrations applied from the installed package)")
            worker = subprocess.Popen([str(liaison), "worker"], cwd=cwd, env=env)  # default data dir: ./data
            check_service(base, cwd / "data")
        finally:
            for name, p in (("worker", worker), ("serve", serve)):
                if p is not None:
                    stop(p)
                    step(f"liaison {name} stopped ({p.returncode})")
    step(f"passed in {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
