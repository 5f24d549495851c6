"""Liveness and a small queue overview."""

from __future__ import annotations

import time

from fastapi import APIRouter
from sqlalchemy import text

from app.api.deps import SessionDep

router = APIRouter(prefix="/api", tags=["health"])


@router.get("/health")
def health(session: SessionDep) -> dict:
    import liaison

    rows = session.exec(text("SELECT status, COUNT(*) AS n FROM job GROUP BY status")).all()  # type: ignore[call-overload]
    workers = session.exec(text("SELECT COUNT(DISTINCT worker_id) FROM task WHERE status = 'running' "  # type: ignore[call-overload]
                                "AND lease_expires_at > :now").bindparams(now=time.time())).scalar_one()
    return {"status": "ok", "engine_version": liaison.__version__, "database": "ok",
            "jobs": {r.status: r.n for r in rows}, "busy_workers": workers}
