"""Live job events over SSE (FastAPI's own ``fastapi.sse``), resumable by ``Last-Event-ID``.

Event types: ``progress`` {job_id, status, trials_done, trials_total}; ``step`` (one
filter step of a trial: trial, step, steps, t, psi, J, sigma_J, refined; kept for the
job's lifetime, so a client that connects late, or follows a short job, gets every step
from t0); ``trial`` (a finished trial's summary); ``status`` {status, ...} when the job
ends, after which the stream closes. An idle stream (a queued job) gets a ``: ping``
comment every ``LIAISON_SSE_KEEPALIVE_S`` seconds (15). Each event's ``id`` is its integer row id.

One :class:`JobFeed` per watched job polls the database and keeps its recent events in
memory; every client of that job reads from it, so 50 clients cost one poll, not 50.
A client resuming from before the feed's window catches up from the database first.
Each batch of events goes out as one chunk (formatted by ``fastapi.sse``), not one
send per event: replaying a job's thousands of steps to 50 clients stays cheap.
"""

from __future__ import annotations

import asyncio
import bisect
import json
import time
from collections.abc import AsyncIterable
from typing import Annotated

from fastapi import APIRouter, Depends, Header, HTTPException, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.sse import KEEPALIVE_COMMENT, EventSourceResponse, format_sse_event
from sqlalchemy import text

from app.lifecycle import FINAL
from app.views import ID_MAX

router = APIRouter(prefix="/api/jobs", tags=["events"])
BATCH = 500  # events read per poll
RETRY_MS = 2000  # reconnection delay suggested to EventSource clients
WINDOW = 20_000  # events a feed keeps in memory
FINAL_WORDS = {s.value for s in FINAL}


def _poll(engine, job_id: int, after: int) -> tuple[str | None, list]:
    with engine.connect() as conn:
        job = conn.execute(text("SELECT status FROM job WHERE id = :j"), {"j": job_id}).one_or_none()
        rows = conn.execute(text("SELECT id, type, data FROM event WHERE job_id = :j AND id > :a ORDER BY id LIMIT :n"),
                            {"j": job_id, "a": after, "n": BATCH}).all()
        conn.rollback()
    return (job.status if job else None), [(r.id, r.type, r.data) for r in rows]


def _head(engine, job_id: int) -> int:
    with engine.connect() as conn:
        head = conn.execute(text("SELECT MAX(id) FROM event WHERE job_id = :j"), {"j": job_id}).scalar()
        conn.rollback()
    return head or 0


class JobFeed:
    """The live tail of one job's events, shared by all its SSE clients.

    ``base`` is the last id *not* in memory: events with ids above it are in ``rows``.
    """

    def __init__(self, engine, job_id: int, period: float, base: int):
        self.engine, self.job_id, self.period = engine, job_id, period
        self.base, self.rows, self.ids = base, [], []
        self.status: str | None = "queued"
        self.clients = 0
        self.changed = asyncio.Event()
        self.task: asyncio.Task | None = None

    async def run(self, registry: dict) -> None:
        try:
            while self.clients > 0:
                head = self.ids[-1] if self.ids else self.base
                self.status, rows = await run_in_threadpool(_poll, self.engine, self.job_id, head)
                if rows:
                    self.rows.extend(rows)
                    self.ids.extend(r[0] for r in rows)
                    self._trim()
                self.changed.set()
                self.changed = asyncio.Event()
                if self.status is None or (self.status in FINAL_WORDS and not rows):
                    return
                if len(rows) < BATCH:
                    await asyncio.sleep(self.period)
        finally:
            registry.pop(self.job_id, None)
            self.changed.set()

    def _trim(self) -> None:
        extra = len(self.rows) - WINDOW
        if extra > 0:
            self.base = self.ids[extra - 1]
            del self.rows[:extra], self.ids[:extra]

    def after(self, cursor: int) -> list:
        return self.rows[bisect.bisect_right(self.ids, cursor):][:BATCH]

    @property
    def ended(self) -> bool:
        return self.task is not None and self.task.done()


async def _feed(request: Request, job_id: int) -> JobFeed:
    registry = request.app.state.__dict__.setdefault("sse_feeds", {})
    feed = registry.get(job_id)
    if feed is None or feed.ended:
        base = await run_in_threadpool(_head, request.app.state.engine, job_id)
        feed = registry.get(job_id)
        if feed is None or feed.ended:
            feed = JobFeed(request.app.state.engine, job_id, request.app.state.settings.sse_poll_s, base)
            registry[job_id] = feed
            feed.clients += 1
            feed.task = asyncio.create_task(feed.run(registry))
            return feed
    feed.clients += 1
    return feed


def existing_job(request: Request, job_id: int) -> int:
    """404 before the stream starts (a generator endpoint cannot answer 404 itself)."""
    with request.app.state.engine.connect() as conn:
        found = 0 < job_id < ID_MAX and conn.execute(text("SELECT 1 FROM job WHERE id = :j"),
                                                     {"j": job_id}).one_or_none() is not None
        conn.rollback()
    if not found:
        raise HTTPException(404, "Job not found")
    return job_id


@router.get("/{job_id}/events", response_model=None,
            responses={200: {"content": {"text/event-stream": {}}}, 404: {"description": "Job not found"}})
async def job_events(request: Request, job_id: Annotated[int, Depends(existing_job)],
                     last_event_id: Annotated[int | None, Header(ge=0, le=2**62)] = None,
                     after: Annotated[int | None, Query(ge=0, le=2**62, description="same as Last-Event-ID")] = None,
                     ) -> EventSourceResponse:
    """The job's events after ``Last-Event-ID`` (or ``after``), then live ones until the job ends."""
    feed = await _feed(request, job_id)
    return EventSourceResponse(_stream(request, feed, last_event_id or after or 0,
                                       request.app.state.settings.sse_keepalive_s),
                               headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


def _encode(rows: list, first: bool) -> tuple[bytes, bool]:
    """One chunk for a batch of rows, and whether the job's final status is among them."""
    out, final = [], False
    for k, (event_id, type_, data) in enumerate(rows):
        out.append(format_sse_event(data_str=data, event=type_, id=str(event_id),
                                    retry=RETRY_MS if first and k == 0 else None))
        if type_ == "status" and json.loads(data).get("status") in FINAL_WORDS:
            final = True
            break
    return b"".join(out), final


async def _stream(request: Request, feed: JobFeed, cursor: int, keepalive_s: float) -> AsyncIterable[bytes]:
    """The events after ``cursor``, then live ones; a ``: ping`` comment after ``keepalive_s``
    seconds without a byte sent (the feed wakes its clients at every poll, so idleness is
    measured by the clock, not by wake-ups)."""
    engine, first, last_sent = request.app.state.engine, True, time.monotonic()
    try:
        while True:
            changed = feed.changed
            if cursor < feed.base:  # older than the feed's window: catch up from the database
                status, rows = await run_in_threadpool(_poll, engine, feed.job_id, cursor)
                if status is None:
                    return
                rows = [r for r in rows if r[0] <= feed.base] or rows
            else:
                rows = feed.after(cursor)
            if rows:
                chunk, final = _encode(rows, first)
                yield chunk
                first, last_sent, cursor = False, time.monotonic(), rows[-1][0]
                if final:
                    return
                continue
            if feed.ended and not feed.after(cursor):  # deleted, or ended before the cursor
                return
            if await request.is_disconnected():
                return
            if await idle_until_change(changed, feed.period, last_sent, keepalive_s):
                yield KEEPALIVE_COMMENT
                last_sent = time.monotonic()
    finally:
        feed.clients -= 1


async def idle_until_change(changed: asyncio.Event, period_s: float, last_sent: float, keepalive_s: float) -> bool:
    """Wait for the feed's next wake-up (at most 5 poll periods, ``period_s`` s each); True
    when a keep-alive is due: ``keepalive_s`` s or more since ``last_sent`` (time.monotonic)."""
    try:
        await asyncio.wait_for(changed.wait(), timeout=5 * period_s)
    except asyncio.TimeoutError:
        pass
    return time.monotonic() - last_sent >= keepalive_s
