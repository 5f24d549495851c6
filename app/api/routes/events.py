"""Live job events over SSE (FastAPI's own ``fastapi.sse``), resumable by ``Last-Event-ID``.

Event types: ``progress`` {job_id, status, trials_done, trials_total}; ``step`` (one
filter step of a running trial: trial, step, steps, t, psi, J, sigma_J, refined);
``trial`` (a finished trial's summary); ``status`` {status, ...} when the job ends,
after which the stream closes. Each event's ``id`` is its integer row id.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterable
from typing import Annotated

from fastapi import APIRouter, Depends, Header, HTTPException, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.sse import EventSourceResponse, ServerSentEvent
from sqlalchemy import text

from app.lifecycle import FINAL
from app.views import ID_MAX

FINAL_WORDS = {s.value for s in FINAL}

router = APIRouter(prefix="/api/jobs", tags=["events"])
BATCH = 500  # events read per poll
RETRY_MS = 2000  # reconnection delay suggested to EventSource clients


def _poll(engine, job_id: int, after: int) -> tuple[str | None, list]:
    with engine.connect() as conn:
        job = conn.execute(text("SELECT status FROM job WHERE id = :j"), {"j": job_id}).one_or_none()
        rows = conn.execute(text("SELECT id, type, data FROM event WHERE job_id = :j AND id > :a ORDER BY id LIMIT :n"),
                            {"j": job_id, "a": after, "n": BATCH}).all()
        conn.rollback()
    return (job.status if job else None), rows


def existing_job(request: Request, job_id: int) -> int:
    """404 before the stream starts (a generator endpoint cannot answer 404 itself)."""
    with request.app.state.engine.connect() as conn:
        found = 0 < job_id < ID_MAX and conn.execute(text("SELECT 1 FROM job WHERE id = :j"),
                                                     {"j": job_id}).one_or_none() is not None
        conn.rollback()
    if not found:
        raise HTTPException(404, "Job not found")
    return job_id


@router.get("/{job_id}/events", response_class=EventSourceResponse,
            responses={200: {"content": {"text/event-stream": {}}}, 404: {"description": "Job not found"}})
async def job_events(request: Request, job_id: Annotated[int, Depends(existing_job)],
                     last_event_id: Annotated[int | None, Header(ge=0, le=2**62)] = None,
                     after: Annotated[int | None, Query(ge=0, le=2**62, description="same as Last-Event-ID")] = None,
                     ) -> AsyncIterable[ServerSentEvent]:
    """The job's events after ``Last-Event-ID`` (or ``after``), then live ones until the job ends."""
    engine, period = request.app.state.engine, request.app.state.settings.sse_poll_s
    cursor, first = last_event_id or after or 0, True
    while True:
        status, rows = await run_in_threadpool(_poll, engine, job_id, cursor)
        if status is None or (status in FINAL_WORDS and not rows):  # deleted, or ended before the cursor
            return
        for r in rows:
            cursor = r.id
            yield ServerSentEvent(event=r.type, id=str(r.id), raw_data=r.data, retry=RETRY_MS if first else None)
            first = False
            if r.type == "status" and json.loads(r.data).get("status") in FINAL_WORDS:
                return
        if len(rows) < BATCH:
            if await request.is_disconnected():
                return
            await asyncio.sleep(period)
