"""Liveness, storage and a small queue overview."""

from __future__ import annotations

import asyncio
import shutil
import socket
import time
from concurrent.futures import ThreadPoolExecutor
from urllib.parse import urlsplit

from fastapi import APIRouter, Request
from sqlalchemy import text

from app import lifecycle, storage, worker_state
from app.core.config import DB_FILENAME
from app.lifecycle import Status

router = APIRouter(prefix="/api", tags=["health"])
# Its own threads: health must answer while the shared pool is full of writers waiting for the lock.
_EXECUTOR = ThreadPoolExecutor(max_workers=2, thread_name_prefix="health")
# The scheduler probe's own threads, so a name lookup that hangs holds neither of those.
_PROBE = ThreadPoolExecutor(max_workers=2, thread_name_prefix="health-dask")
DASK_PROBE_S = 2.0  # seconds health waits for the Dask scheduler to accept a connection


def _storage(conn, data_dir) -> dict:
    """Can results be written? A probe write in the data directory, and the write failures
    that tasks are waiting to retry."""
    probe = storage.probe_writable(data_dir)
    waiting = lifecycle.pending_storage_errors(conn)
    try:
        free = shutil.disk_usage(data_dir).free
    except OSError:
        free = None
    error = probe or (next(iter(waiting.values())) if waiting else None)
    return {"ok": error is None, "error": error, "free_bytes": free, "jobs_waiting": sorted(waiting)}


def _dask(address: str | None) -> dict | None:
    """Does the scheduler ``LIAISON_DASK_SCHEDULER`` names accept a TCP connection within
    :data:`DASK_PROBE_S`? None when it is unset (trials run locally). A port that answers is
    not proof of a working cluster, but a wrong name or a dead scheduler is caught here."""
    if not address:
        return None
    try:
        _PROBE.submit(_connect, address).result(timeout=DASK_PROBE_S)
        error = None
    except TimeoutError:  # the future's or the socket's (both TimeoutError since Python 3.11)
        error = f"no answer within {DASK_PROBE_S:g} s"
    except (OSError, ValueError) as exc:
        error = str(exc) or type(exc).__name__
    return {"ok": error is None, "address": address,
            "error": None if error is None else f"LIAISON_DASK_SCHEDULER={address}: {error}"}


def _connect(address: str) -> None:
    url = urlsplit(address if "://" in address else f"tcp://{address}")
    if url.scheme not in ("tcp", "tls") or not url.hostname or url.port is None:
        raise ValueError("not a tcp://host:port address")
    with socket.create_connection((url.hostname, url.port), timeout=DASK_PROBE_S):
        pass


def _missing_database(data_dir) -> str | None:
    """Why the database file is not there (a data volume not mounted, or removed), or None.
    Checked before connecting: a connection would create an empty file in its place."""
    db = data_dir / DB_FILENAME
    if db.is_file():
        return None
    where = "the data directory is missing" if not data_dir.is_dir() else "not found"
    return f"database {db}: {where} (is the data volume mounted?)"


@router.get("/health")
async def health(request: Request) -> dict:
    """``status`` is ``ok``, or ``degraded`` naming why in ``problems``: storage cannot be
    written (jobs then wait, see ``storage``), the database file is missing (a data volume
    not mounted), or the Dask scheduler does not answer (``dask``). ``workers_starting``:
    workers still loading the engine (queued jobs wait for them, up to about a minute)."""
    state = request.app.state
    return await asyncio.get_running_loop().run_in_executor(_EXECUTOR, _health, state.health_engine,
                                                            state.settings.data_dir, state.settings.dask_scheduler)


def _health(engine, data_dir, dask_scheduler: str | None = None) -> dict:
    import liaison

    missing = _missing_database(data_dir)
    rows, workers = [], 0
    if missing is None:
        with engine.connect() as conn:
            rows = conn.execute(text("SELECT status, COUNT(*) AS n FROM job GROUP BY status")).all()
            workers = conn.execute(text("SELECT COUNT(DISTINCT worker_id) FROM task WHERE status = :running "
                                        "AND lease_expires_at > :now"),
                                   {"running": Status.running.value, "now": time.time()}).scalar_one()
            store = _storage(conn, data_dir)
            conn.rollback()
    else:
        probe = storage.probe_writable(data_dir)
        store = {"ok": probe is None, "error": probe, "free_bytes": None, "jobs_waiting": []}
    dask = _dask(dask_scheduler)
    problems = [p for p in (missing, None if store["ok"] else f"storage: {store['error']}",
                            None if dask is None or dask["ok"] else dask["error"]) if p]
    return {"status": "degraded" if problems else "ok", "problems": problems, "engine_version": liaison.__version__,
            "database": missing or "ok", "storage": store, "dask": dask, "jobs": {r.status: r.n for r in rows},
            "busy_workers": workers, "workers_starting": worker_state.starting(data_dir)}
