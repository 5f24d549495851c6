"""Helpers for the service tests: small scenarios, real subprocesses, polling."""

from __future__ import annotations

import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import httpx

from liaison.catalog import get_preset

ROOT = Path(__file__).resolve().parent.parent
FAST_ENV = {"LIAISON_LEASE_S": "2", "LIAISON_POLL_S": "0.1", "LIAISON_FLUSH_S": "0.1", "LIAISON_LOG_LEVEL": "WARNING"}


def small_scenario(name: str = "small", steps: int = 10, count: int = 12, trials: int = 2, seed: int = 7) -> dict:
    """vesta-j2 with a short run and a small grid (well under a second per trial)."""
    d = get_preset("vesta-j2").model_dump(mode="json")
    d.update(name=name, steps=steps, trials=trials, seed=seed)
    d["mmae"]["grids"]["J2"]["count"] = count
    return d


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def env(**extra) -> dict:
    e = {**os.environ, **FAST_ENV, **{k: str(v) for k, v in extra.items()}}
    e["PYTHONPATH"] = str(ROOT) + os.pathsep + e.get("PYTHONPATH", "")
    return e


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "app.cli", *args]


def run_migrate(data_dir: Path) -> None:
    subprocess.run(cli("migrate", "--data-dir", str(data_dir)), check=True, env=env(), cwd=ROOT,
                   capture_output=True, timeout=120)


def start_worker(data_dir: Path, code: str | None = None, **extra) -> subprocess.Popen:
    """A real ``worker`` process; ``code`` runs first (e.g. to wrap the engine for a fault)."""
    if code is None:
        cmd = cli("worker", "--data-dir", str(data_dir))
    else:
        cmd = [sys.executable, "-c", f"{code}\nimport sys\nfrom app.cli import main\n"
               f"sys.exit(main(['worker', '--data-dir', {str(data_dir)!r}]))"]
    return subprocess.Popen(cmd, env=env(**extra), cwd=ROOT)


def stop(proc: subprocess.Popen, sig=signal.SIGTERM, timeout: float = 20.0) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


class Server:
    """``python -m app.cli serve`` on a free 127.0.0.1 port."""

    def __init__(self, data_dir: Path, workers: int = 1, **extra):
        self.data_dir, self.workers, self.extra = data_dir, workers, extra
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None

    def start(self) -> "Server":
        self.proc = subprocess.Popen(cli("serve", "--host", "127.0.0.1", "--port", str(self.port), "--data-dir",
                                         str(self.data_dir), "--workers", str(self.workers)),
                                     env=env(**self.extra), cwd=ROOT)
        wait_for(lambda: _up(self.url), timeout=60, what="server up")
        return self

    def stop(self, sig=signal.SIGTERM) -> int:
        return stop(self.proc, sig) if self.proc else 0

    def client(self, **kw) -> httpx.Client:
        headers = {"X-Requested-With": "tests", **kw.pop("headers", {})}  # body-less writes need a custom header
        return httpx.Client(base_url=self.url, timeout=30, headers=headers, **kw)


@contextmanager
def running_server(data_dir: Path, workers: int = 1, **extra):
    server = Server(data_dir, workers, **extra).start()
    try:
        yield server
    finally:
        server.stop()


def _up(url: str) -> bool:
    try:
        return httpx.get(url + "/api/health", timeout=2).status_code == 200
    except httpx.HTTPError:
        return False


def wait_for(pred, timeout: float = 60.0, period: float = 0.1, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(period)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def query(data_dir: Path, sql: str, params=()) -> list[tuple]:
    """Read the service database directly (read-only, for assertions)."""
    con = sqlite3.connect(f"file:{data_dir / 'liaison.sqlite'}?mode=ro", uri=True, timeout=30)
    try:
        return con.execute(sql, params).fetchall()
    finally:
        con.close()


def job_status(data_dir: Path, job_id: int) -> str:
    return query(data_dir, "SELECT status FROM job WHERE id = ?", (job_id,))[0][0]


def parse_sse(text: str) -> list[dict]:
    """Events of an SSE body: [{'event', 'id', 'data'}...] (comments skipped)."""
    events = []
    for block in text.replace("\r\n", "\n").split("\n\n"):
        ev = {}
        for line in block.split("\n"):
            if not line or line.startswith(":"):
                continue
            key, _, value = line.partition(":")
            value = value[1:] if value.startswith(" ") else value
            ev[key] = ev.get(key, "") + ("\n" if key == "data" and key in ev else "") + value
        if "event" in ev or "data" in ev:
            events.append(ev)
    return events
