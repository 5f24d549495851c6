"""Load test of the service (issue 3, point 9): 50 jobs at once, 50 SSE clients.

Starts ``python -m app.cli serve`` on a free 127.0.0.1 port over a temporary data dir,
then (1) submits ``--jobs`` small jobs concurrently and waits until all have succeeded,
(2) submits one longer job and holds ``--clients`` SSE streams on it until it ends.
Prints a JSON report, with the p95 latency of ``GET /api/health`` sampled every 0.2 s
through both phases. ``tests/test_service_load.py`` runs it in CI (p95 under 250 ms).

    .venv/bin/python scripts/load_test.py --jobs 50 --clients 50 --workers 2
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent


def small_job(seed: int) -> dict:
    sys.path.insert(0, str(ROOT))
    from liaison.catalog import get_preset

    d = get_preset("vesta-j2").model_dump(mode="json")
    d.update(name=f"load-{seed}", steps=10, trials=2, seed=seed)
    d["mmae"]["grids"]["J2"]["count"] = 12
    return {"scenario": d}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(data_dir: Path, workers: int) -> tuple[subprocess.Popen, str]:
    port = free_port()
    env = {**os.environ, "LIAISON_POLL_S": "0.1", "LIAISON_LOG_LEVEL": "WARNING", "OPENBLAS_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--data-dir",
                             str(data_dir), "--workers", str(workers)], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(url + "/api/health", timeout=2).status_code == 200:
                return proc, url
        except httpx.HTTPError:
            time.sleep(0.2)
    proc.kill()
    raise RuntimeError("server did not start")


def p95(xs: list[float]) -> float | None:
    return round(sorted(xs)[min(len(xs) - 1, int(0.95 * len(xs)))], 3) if xs else None


async def sample_health(client: httpx.AsyncClient, stop: asyncio.Event, out: list[float]) -> None:
    """GET /api/health every 0.2 s until ``stop``; latencies (s) go to ``out``."""
    while not stop.is_set():
        t = time.perf_counter()
        r = await client.get("/api/health")
        r.raise_for_status()
        out.append(time.perf_counter() - t)
        await asyncio.sleep(0.2)


async def submit_many(client: httpx.AsyncClient, n: int) -> dict:
    async def one(k):
        t = time.perf_counter()
        r = await client.post("/api/jobs", json=small_job(1000 + k))
        r.raise_for_status()
        return r.json()["id"], time.perf_counter() - t

    health, stop = [], asyncio.Event()
    sampler = asyncio.create_task(sample_health(client, stop, health))
    t0 = time.perf_counter()
    done = await asyncio.gather(*(one(k) for k in range(n)))
    submitted = time.perf_counter() - t0
    ids = [i for i, _ in done]
    lat = sorted(dt for _, dt in done)
    while True:
        page = (await client.get("/api/jobs", params={"limit": 500})).json()["items"]
        states = {j["id"]: j["status"] for j in page if j["id"] in ids}
        if all(s in ("succeeded", "failed", "cancelled") for s in states.values()) and len(states) == n:
            break
        await asyncio.sleep(0.25)
    total = time.perf_counter() - t0
    stop.set()
    await sampler
    ok = sum(s == "succeeded" for s in states.values())
    results_ok = 0
    for i in ids:
        r = await client.get(f"/api/jobs/{i}/results")
        results_ok += r.status_code == 200 and r.json()["summary"]["n_trials"] == 2
    return {"jobs": n, "succeeded": ok, "results_ok": results_ok, "submit_wall_s": round(submitted, 3),
            "submit_latency_p50_s": round(statistics.median(lat), 3), "submit_latency_max_s": round(lat[-1], 3),
            "all_complete_s": round(total, 2), "jobs_per_s": round(n / total, 2),
            "health_latency_p95_s": p95(health), "health_samples": len(health),
            "health_latency_first5_s": [round(x, 3) for x in health[:5]]}


def _watched_scenario(trials: int) -> dict:
    """vesta-j2 with the bank run to the end (no hand-over, no smoother): about 0.3 s per trial,
    so the watched job is still running while the clients connect."""
    from liaison.catalog import get_preset

    d = get_preset("vesta-j2").model_dump(mode="json")
    d.update(name="load-watched", trials=trials)
    d["estimator"].update(handover="none", smoother=False)
    return d


async def sse_clients(url: str, client: httpx.AsyncClient, n: int, trials: int) -> dict:
    jid = (await client.post("/api/jobs", json={"scenario": _watched_scenario(trials), "seed": 1})).json()["id"]
    connected = asyncio.Event()
    n_open = 0

    async def listen(k):
        nonlocal n_open
        counts = {"step": 0, "trial": 0, "progress": 0, "status": 0}
        final, t0 = None, time.perf_counter()
        async with httpx.AsyncClient(base_url=url, timeout=120) as c:
            async with c.stream("GET", f"/api/jobs/{jid}/events") as r:
                n_open += 1
                if n_open == n:
                    connected.set()
                buf = ""
                async for chunk in r.aiter_text():
                    buf += chunk
                    *blocks, buf = buf.split("\n\n")
                    for b in blocks:
                        ev = dict(line.split(": ", 1) for line in b.split("\n") if ": " in line and not line.startswith(":"))
                        if ev.get("event") in counts:
                            counts[ev["event"]] += 1
                        if ev.get("event") == "status":
                            final = json.loads(ev["data"])["status"]
        return {"counts": counts, "final": final, "seconds": time.perf_counter() - t0}

    t0 = time.perf_counter()
    tasks = [asyncio.create_task(listen(k)) for k in range(n)]
    await asyncio.wait_for(connected.wait(), 60)
    connect_s = time.perf_counter() - t0
    status_at_connect = (await client.get(f"/api/jobs/{jid}")).json()["status"]
    health, stop = [], asyncio.Event()
    sampler = asyncio.create_task(sample_health(client, stop, health))  # API responsiveness while 50 streams are open
    await asyncio.gather(*tasks)
    stop.set()
    await sampler
    out = [t.result() for t in tasks]
    return {"clients": n, "connected": n_open, "all_connected_s": round(connect_s, 3),
            "job_status_when_all_connected": status_at_connect,
            "got_final_status": sum(o["final"] == "succeeded" for o in out),
            "step_events_min": min(o["counts"]["step"] for o in out),
            "step_events_max": max(o["counts"]["step"] for o in out),
            "trial_events_min": min(o["counts"]["trial"] for o in out),
            "stream_seconds_max": round(max(o["seconds"] for o in out), 2),
            "health_latency_max_s": round(max(health), 3) if health else None,
            "health_latency_p50_s": round(statistics.median(health), 3) if health else None,
            "health_latency_p95_s": p95(health), "health_samples": len(health)}


async def main_async(url: str, jobs: int, clients: int, trials: int) -> dict:
    limits = httpx.Limits(max_connections=200, max_keepalive_connections=50)
    async with httpx.AsyncClient(base_url=url, timeout=120, limits=limits) as client:
        return {"submit": await submit_many(client, jobs), "sse": await sse_clients(url, client, clients, trials)}


def run(jobs: int = 50, clients: int = 50, workers: int = 2, trials: int = 40) -> dict:
    with tempfile.TemporaryDirectory(prefix="liaison-load-") as tmp:
        proc, url = start_server(Path(tmp) / "data", workers)
        try:
            report = asyncio.run(main_async(url, jobs, clients, trials))
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=30)
    report["workers"] = workers
    report["cpus"] = os.cpu_count()
    return report


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--jobs", type=int, default=50)
    p.add_argument("--clients", type=int, default=50)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--trials", type=int, default=40, help="trials of the job the SSE clients watch (vesta-j2)")
    a = p.parse_args()
    print(json.dumps(run(a.jobs, a.clients, a.workers, a.trials), indent=2))
