"""Liveness, storage and a small queue overview."""

from __future__ import annotations

import asyncio
import shutil
import time
from concurrent.futures import ThreadPoolExecutor

from fastapi import APIRouter, Request
from sqlalchemy import text

from app import lifecycle, storage, worker_state
from app.lifecycle import Status

router = APIRouter(prefix="/api", tags=["health"])
# Its own threads: health must answer while the shared pool is full of writers waiting for the lock.
_EXECUTOR = ThreadPoolExecutor(max_workers=2, thread_name_prefix="health")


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


@router.get("/health")
async def health(request: Request) -> dict:
    """``status`` is ``ok``, or ``degraded`` when storage cannot be written (jobs then wait, see ``storage``).
    ``workers_starting``: workers still loading the engine (queued jobs wait for them, up to about a minute)."""
    state = request.app.state
    return await asyncio.get_running_loop().run_in_executor(_EXECUTOR, _health, state.health_engine,
                                                            state.settings.data_dir)


def _health(engine, data_dir) -> dict:
    import liaison

    with engine.connect() as conn:
        rows = conn.execute(text("SELECT status, COUNT(*) AS n FROM job GROUP BY status")).all()
        workers = conn.execute(text("SELECT COUNT(DISTINCT worker_id) FROM task WHERE status = :running "
                                    "AND lease_expires_at > :now"),
                               {"running": Status.running.value, "now": time.time()}).scalar_one()
        store = _storage(conn, data_dir)
        conn.rollback()
    return {"status": "ok" if store["ok"] else "degraded", "engine_version": liaison.__version__, "database": "ok",
            "storage": store, "jobs": {r.status: r.n for r in rows}, "busy_workers": workers,
            "workers_starting": worker_state.starting(data_dir)}
