"""Service entry points: ``serve`` (migrations + API + dashboard + N workers) and ``worker``.

``liaison/cli.py`` wires these as ``liaison serve`` and ``liaison worker``; until then
``python -m app.cli serve|worker|migrate`` does the same.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

log = logging.getLogger("liaison.serve")

RESTART_BACKOFF_S = (1.0, 2.0, 5.0, 10.0)  # delays before restarting a worker that keeps dying
STOP_GRACE_S = 10.0  # seconds a worker gets to hand back its task on shutdown


def _settings(data_dir):
    from app.core.config import get_settings

    return get_settings(data_dir=data_dir)


def _logging() -> None:
    logging.basicConfig(level=os.environ.get("LIAISON_LOG_LEVEL", "INFO"),
                        format="%(asctime)s %(levelname)s %(name)s[%(process)d] %(message)s")


def migrate(data_dir: str | os.PathLike | None = None) -> int:
    """Apply the Alembic migrations to ``<data_dir>/liaison.sqlite`` (compose's one-shot ``migrate``)."""
    from app.migrate import upgrade

    _logging()
    settings = _settings(data_dir)
    upgrade(settings)
    log.info("database at %s is at the head revision", settings.db_path)
    return 0


def worker(data_dir: str | os.PathLike | None = None) -> int:
    """Run one worker process against the database until SIGTERM/SIGINT."""
    from app.worker.runner import Worker

    _logging()
    w = Worker(_settings(data_dir))

    def _stop(signum, _frame):
        log.info("worker %s: signal %s, stopping after handing back its task", w.worker_id, signum)
        w.shutdown.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    log.info("worker %s on %s (%s)", w.worker_id, w.settings.db_path,
             f"dask {w.settings.dask_scheduler}" if w.settings.dask_scheduler else "local")
    return w.run()


class WorkerPool:
    """N ``worker`` subprocesses, restarted when they die, stopped with SIGTERM."""

    def __init__(self, n: int, data_dir: Path):
        self.n, self.data_dir = n, data_dir
        self.procs: list[subprocess.Popen | None] = [None] * n
        self.deaths = [0] * n
        self.stopping = threading.Event()
        self._thread = threading.Thread(target=self._supervise, name="worker-supervisor", daemon=True)

    def _spawn(self, k: int) -> None:
        cmd = [sys.executable, "-m", "app.cli", "worker", "--data-dir", str(self.data_dir)]
        env = {**os.environ, "LIAISON_PARENT_PID": str(os.getpid())}  # workers stop if serve dies
        self.procs[k] = subprocess.Popen(cmd, env=env, start_new_session=True)  # we deliver the signals
        log.info("started worker %d (pid %d)", k, self.procs[k].pid)

    def start(self) -> None:
        for k in range(self.n):
            self._spawn(k)
        self._thread.start()

    def _supervise(self) -> None:
        while not self.stopping.wait(1.0):
            for k, p in enumerate(self.procs):
                if p is not None and p.poll() is not None and not self.stopping.is_set():
                    delay = RESTART_BACKOFF_S[min(self.deaths[k], len(RESTART_BACKOFF_S) - 1)]
                    self.deaths[k] += 1
                    log.warning("worker %d (pid %d) exited with %s; restarting in %.0f s", k, p.pid, p.returncode, delay)
                    if self.stopping.wait(delay):
                        return
                    self._spawn(k)

    def stop(self) -> None:
        self.stopping.set()
        live = [p for p in self.procs if p is not None and p.poll() is None]
        for p in live:
            p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_S
        for p in live:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("worker pid %d did not stop; killing it (its lease will expire)", p.pid)
                p.kill()
                p.wait()


DEMO_PRESET, DEMO_TRIALS = "vesta-j2", 20  # the embedded default study of `liaison serve --demo`


def queue_demo_job(settings) -> int | None:
    """Queue the default study (vesta-j2, 20 trials) if the database holds no job yet."""
    from sqlalchemy import text

    from app.lifecycle import insert_job
    from app.db import make_engine
    from liaison import __version__
    from liaison.catalog import get_preset

    engine = make_engine(settings)
    try:
        with engine.begin() as conn:
            if conn.execute(text("SELECT COUNT(*) FROM job")).scalar_one():
                return None
            scenario = get_preset(DEMO_PRESET).model_copy(update={"trials": DEMO_TRIALS})
            return insert_job(conn, scenario=scenario, preset=DEMO_PRESET, scenario_id=None, engine_version=__version__)
    finally:
        engine.dispose()


def serve(host: str = "127.0.0.1", port: int = 8000, data_dir: str | os.PathLike | None = None,
          workers: int | None = None, demo: bool = False) -> int:
    """Apply migrations, start N workers (default: CPU count; 0 = API only) and the API + dashboard.

    With ``demo``, an empty database first gets the default study queued, so the
    dashboard opens on a job running live.
    """
    import uvicorn

    from app.main import create_app
    from app.migrate import upgrade

    _logging()
    settings = _settings(data_dir)
    upgrade(settings)
    if demo and (job_id := queue_demo_job(settings)) is not None:
        log.info("queued the default study (%s, %d trials) as job %d", DEMO_PRESET, DEMO_TRIALS, job_id)
    n = (os.cpu_count() or 1) if workers is None else int(workers)
    if n < 0:
        raise SystemExit("--workers must be >= 0")
    pool = WorkerPool(n, settings.data_dir)
    config = uvicorn.Config(create_app(settings), host=host, port=port, log_level="info",
                            timeout_graceful_shutdown=3, lifespan="off")
    server = uvicorn.Server(config)
    log.info("liaison serve: http://%s:%d (data %s, %d workers)", host, port, settings.data_dir, n)
    # uvicorn captures SIGINT/SIGTERM while it runs and re-raises them afterwards to the
    # handlers that were installed before: make those no-ops so the workers get stopped.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: None)
    pool.start()
    try:
        server.run()
    finally:
        pool.stop()
    log.info("liaison serve stopped")
    return 0 if server.started else 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m app.cli", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("serve", help="migrations + API + dashboard + N workers")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=8000)
    s.add_argument("--data-dir", default=None, help="default: $LIAISON_DATA_DIR or ./data")
    s.add_argument("--workers", type=int, default=None, help="worker processes (default: CPU count; 0 = API only)")
    s.add_argument("--demo", action="store_true", help="queue the default study if the database is empty")
    w = sub.add_parser("worker", help="one worker process")
    w.add_argument("--data-dir", default=None)
    m = sub.add_parser("migrate", help="apply the database migrations and exit")
    m.add_argument("--data-dir", default=None)
    args = p.parse_args(argv)
    if args.cmd == "serve":
        return serve(args.host, args.port, args.data_dir, args.workers, args.demo)
    if args.cmd == "worker":
        return worker(args.data_dir)
    return migrate(args.data_dir)


if __name__ == "__main__":
    sys.exit(main())
