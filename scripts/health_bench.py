"""Benchmark of ``GET /api/health`` under SSE load (issue 26, finding 2): a script, not a timed test.

Starts ``python -m app.cli serve --workers 0`` on a free 127.0.0.1 port over a temporary data
dir (so nothing runs and every job stays queued), then measures the health latency in two
phases, each sampled ``--samples`` times, one request every 0.1 s:

1. ``--jobs`` queued jobs (20) and ``--job-clients`` SSE streams (50) spread over them;
2. one bounds study of ``--cells`` cells (10,000) and ``--study-clients`` SSE streams (20) on it,
   sampled while the clients load the study's cells and once all have them (the time that
   took is reported, with the time of the study's POST, of a small job's POST sent 1 s into
   it, of the study list, of the study's read and of its cancel).

Each health sample also gives ``server_cpu_share``: the server's CPU seconds per wall second
meanwhile, which does not depend on what else loads the machine.

Prints one JSON report (milliseconds). ``--source DIR`` runs the server from another checkout
of the project (for example ``git archive main | tar -x -C /tmp/main``), so one run of this
script can measure the code before and after a change on the same machine:

    nice -n 5 .venv/bin/python scripts/health_bench.py
    nice -n 5 .venv/bin/python scripts/health_bench.py --source /tmp/main --cells 10000

Every target is 127.0.0.1; every loop is bounded in count and time (``--timeout``).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent
HDR = {"X-Requested-With": "health_bench"}


BASE: dict = {}  # vesta-j2 as the server under test serves it (GET /api/presets/vesta-j2)


def small_scenario(steps: int = 10) -> dict:
    """vesta-j2 with 10 steps, 2 trials and a 12-value grid."""
    d = json.loads(json.dumps(BASE))
    d.update(name="bench", steps=steps, trials=2, seed=1)
    d["mmae"]["grids"]["J2"]["count"] = 12
    return d


def study_body(cells: int) -> dict:
    """A bounds study of ``cells`` cells over two inclination axes (``cells`` = a x b, a <= 100)."""
    a = min(100, cells)
    b = max(1, cells // a)
    return {"name": "bench", "base": small_scenario(), "mode": "bounds", "trials": 1, "seed": 1,
            "axes": [{"path": "orbits.0.i", "start": 10, "stop": 170, "count": a},
                     {"path": "orbits.1.i", "start": 10, "stop": 170, "count": b}]}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    def __init__(self, source: Path, data_dir: Path):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = {**os.environ, "PYTHONPATH": str(source), "LIAISON_LOG_LEVEL": "WARNING"}
        self.proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--host", "127.0.0.1", "--port",
                                      str(self.port), "--data-dir", str(data_dir), "--workers", "0"],
                                     cwd=source, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(self.url + "/api/health", timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                time.sleep(0.2)
        raise RuntimeError("the server did not start in 60 s")

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


class Streams:
    """``n`` SSE clients in threads; ``ready`` counts those that got a first ``marker`` line."""

    def __init__(self, urls: list[str], marker: str, timeout: float):
        self.ready, self.events, self.stop = 0, 0, threading.Event()
        self.lock = threading.Lock()
        self.threads = [threading.Thread(target=self._watch, args=(u, marker, timeout), daemon=True) for u in urls]
        for t in self.threads:
            t.start()

    def _watch(self, url: str, marker: str, timeout: float) -> None:
        seen = False
        try:
            with httpx.stream("GET", url, timeout=timeout) as r:
                for line in r.iter_lines():
                    if line.startswith("event:"):
                        with self.lock:
                            self.events += 1
                    if not seen and line.startswith(marker):
                        seen = True
                        with self.lock:
                            self.ready += 1
                    if self.stop.is_set():
                        return
        except httpx.HTTPError:
            return

    def close(self) -> None:
        self.stop.set()


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (Linux /proc; 0 elsewhere)."""
    try:
        fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def sample_health(url: str, n: int, period: float = 0.1, pid: int | None = None) -> dict:
    """p50, p95 and max of ``n`` sequential health requests, ms, and (with ``pid``) the server's
    CPU share meanwhile (CPU seconds / wall seconds: independent of what else loads the machine)."""
    times, cpu0, start = [], cpu_s(pid) if pid else 0.0, time.monotonic()
    for _ in range(n):
        t0 = time.perf_counter()
        try:
            httpx.get(url + "/api/health", timeout=30)
        except httpx.HTTPError:
            pass
        times.append(1e3 * (time.perf_counter() - t0))
        time.sleep(period)
    times.sort()
    out = {"n": n, "p50_ms": round(statistics.median(times), 1),
           "p95_ms": round(times[min(n - 1, int(0.95 * n))], 1), "max_ms": round(times[-1], 1)}
    if pid:
        out["server_cpu_share"] = round((cpu_s(pid) - cpu0) / (time.monotonic() - start), 3)
    return out


def timed(fn) -> tuple[float, object]:
    t0 = time.perf_counter()
    out = fn()
    return round(1e3 * (time.perf_counter() - t0), 1), out


def phase_jobs(server: Server, c: httpx.Client, jobs: int, clients: int, samples: int, timeout: float) -> dict:
    ids = [c.post("/api/jobs", json={"scenario": small_scenario()}).json()["id"] for _ in range(jobs)]
    streams = Streams([f"{server.url}/api/jobs/{ids[k % jobs]}/events" for k in range(clients)], "event:", timeout)
    deadline = time.monotonic() + timeout
    while streams.ready < clients and time.monotonic() < deadline:
        time.sleep(0.1)
    out = {"jobs": jobs, "clients": clients, "clients_ready": streams.ready, "health": sample_health(server.url, samples, pid=server.proc.pid)}
    streams.close()
    for i in ids:
        c.post(f"/api/jobs/{i}/cancel")
    return out


def phase_study(server: Server, c: httpx.Client, cells: int, clients: int, samples: int, timeout: float) -> dict:
    beside = {}

    def small_post():  # a job submitted while the study is being created: how long it waits for the lock
        time.sleep(1.0)
        beside["ms"], _ = timed(lambda: c.post("/api/jobs", json={"scenario": small_scenario()}, timeout=timeout))

    t = threading.Thread(target=small_post, daemon=True)
    t.start()
    post_ms, r = timed(lambda: c.post("/api/studies", json=study_body(cells), timeout=timeout))
    t.join(timeout)
    if r.status_code != 201:
        return {"cells": cells, "error": f"{r.status_code} {r.text[:300]}"}
    study_id = r.json()["id"]
    t0 = time.monotonic()
    streams = Streams([f"{server.url}/api/studies/{study_id}/events"] * clients, "event: progress", timeout)
    during = sample_health(server.url, samples, pid=server.proc.pid)  # while the clients load the study's cells
    deadline = t0 + timeout
    while streams.ready < clients and time.monotonic() < deadline:
        time.sleep(0.1)
    ready_s = round(time.monotonic() - t0, 1)
    idle = sample_health(server.url, samples, pid=server.proc.pid)
    list_ms, _ = timed(lambda: c.get("/api/studies", timeout=timeout))
    read_ms, _ = timed(lambda: c.get(f"/api/studies/{study_id}", timeout=timeout))
    cancel_ms, r = timed(lambda: c.post(f"/api/studies/{study_id}/cancel", timeout=timeout))
    streams.close()
    return {"cells": len(r.json().get("cells", [])) if r.status_code == 200 else cells, "clients": clients,
            "clients_ready": streams.ready, "clients_ready_s": ready_s, "post_ms": post_ms, "job_post_beside_ms": beside.get("ms"), "list_ms": list_ms, "read_ms": read_ms,
            "cancel_ms": cancel_ms, "cancel_status": r.status_code, "health_while_loading": during,
            "health_after": idle}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--source", type=Path, default=ROOT, help="the checkout whose server is measured")
    ap.add_argument("--jobs", type=int, default=20)
    ap.add_argument("--job-clients", type=int, default=50)
    ap.add_argument("--cells", type=int, default=10_000)
    ap.add_argument("--study-clients", type=int, default=20)
    ap.add_argument("--samples", type=int, default=100, help="health requests per phase")
    ap.add_argument("--timeout", type=float, default=120.0, help="seconds any one wait may take")
    args = ap.parse_args(argv)
    report = {"source": str(args.source)}
    with tempfile.TemporaryDirectory(prefix="health-bench-") as tmp:
        server = Server(args.source.resolve(), Path(tmp) / "data")
        try:
            with httpx.Client(base_url=server.url, headers=HDR, timeout=args.timeout) as c:
                BASE.update(c.get("/api/presets/vesta-j2").raise_for_status().json())
                report["idle"] = sample_health(server.url, min(20, args.samples), pid=server.proc.pid)
                report["queued_jobs"] = phase_jobs(server, c, args.jobs, args.job_clients, args.samples, args.timeout)
                report["study"] = phase_study(server, c, args.cells, args.study_clients, args.samples, args.timeout)
        finally:
            server.stop()
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
