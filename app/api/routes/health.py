"""Liveness, storage and a small queue overview."""

from __future__ import annotations

import shutil
import time

from fastapi import APIRouter
from sqlalchemy import text

from app import lifecycle, storage
from app.api.deps import SessionDep, SettingsDep
from app.lifecycle import Status

router = APIRouter(prefix="/api", tags=["health"])


def _storage(session, data_dir) -> dict:
    """Can results be written? A probe write in the data directory, and the write failures
    that tasks are waiting to retry."""
    probe = storage.probe_writable(data_dir)
    waiting = lifecycle.pending_storage_errors(session.connection())
    try:
        free = shutil.disk_usage(data_dir).free
    except OSError:
        free = None
    error = probe or (next(iter(waiting.values())) if waiting else None)
    return {"ok": error is None, "error": error, "free_bytes": free, "jobs_waiting": sorted(waiting)}


@router.get("/health")
def health(session: SessionDep, settings: SettingsDep) -> dict:
    """``status`` is ``ok``, or ``degraded`` when storage cannot be written (jobs then wait, see ``storage``)."""
    import liaison

    rows = session.exec(text("SELECT status, COUNT(*) AS n FROM job GROUP BY status")).all()  # type: ignore[call-overload]
    workers = session.exec(text("SELECT COUNT(DISTINCT worker_id) FROM task WHERE status = :running "  # type: ignore[call-overload]
                                "AND lease_expires_at > :now").bindparams(running=Status.running.value,
                                                                          now=time.time())).scalar_one()
    store = _storage(session, settings.data_dir)
    return {"status": "ok" if store["ok"] else "degraded", "engine_version": liaison.__version__, "database": "ok",
            "storage": store, "jobs": {r.status: r.n for r in rows}, "busy_workers": workers}
