"""Design studies: create, list, read, cancel, delete, results (JSON, CSV, NetCDF) and SSE.

Thin handlers over :mod:`app.studies`. A study is validated whole before anything is
queued: a bad axis or a bad cell is a 422 naming the field (``axes.1.path``, or
``cells.7.orbits.1.i`` with the cell's axis values in the message), and the whole study
counts against the budget.
"""

from __future__ import annotations

import asyncio
import bisect
import csv
import io
import json
import time
from typing import Annotated, Any

from fastapi import APIRouter, Header, HTTPException, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.sse import KEEPALIVE_COMMENT, EventSourceResponse, format_sse_event
from sqlmodel import Session

from app import studies
from app.api.deps import SessionDep, SettingsDep, WriteAuth, WriteSessionDep
from app.api.errors import located_error
from app.api.routes.events import idle_until_change
from app.lifecycle import FINAL, Status
from app.study_models import Study
from app.views import ID_MAX
from liaison.study import StudyError, StudySpec, cell_keys, check_study_budget, expand

router = APIRouter(prefix="/api/studies", tags=["studies"])
RETRY_MS = 2000  # reconnection delay suggested to EventSource clients
RETRY = f"retry: {RETRY_MS}\n\n".encode()  # sent once, before a client's first cell event
FINAL_WORDS = {s.value for s in FINAL}


def _cells(spec: StudySpec, settings):
    if spec.trials > settings.max_trials:
        raise located_error(("trials",), f"at most {settings.max_trials} trials per cell (LIAISON_MAX_TRIALS)",
                            "less_than_equal")
    try:
        cells = expand(spec)
        check_study_budget(spec, cells, work=settings.budget_work, memory_bytes=settings.budget_memory_bytes,
                           stored_bytes=settings.budget_stored_bytes)
    except StudyError as exc:
        raise located_error(exc.loc, exc.msg, exc.type) from None
    return cells


@router.post("", status_code=201, dependencies=[WriteAuth])
def create_study(body: StudySpec, session: WriteSessionDep, settings: SettingsDep) -> dict[str, Any]:
    """Queue a study: one ordinary job per cell, all on the study's seed.

    ``{"base": "vesta-j2", "axes": [{"path": "orbits.1.i", "values": [60, 90, 120]}], "trials": 20, "seed": 1}``
    """
    import liaison

    cells = _cells(body, settings)  # validation, budget and the rows' JSON: all before the write lock
    prepared = studies.prepare_cells(body, cells)
    preset = body.base if isinstance(body.base, str) else None
    study_id = studies.insert_study(session.connection(), spec=body, cells=cells, preset=preset,
                                    engine_version=liaison.__version__, prepared=prepared)
    session.commit()
    return studies.read_study(session, study_id)


@router.get("")
def list_studies(session: SessionDep, limit: Annotated[int, Query(ge=1, le=500)] = 50,
                 offset: Annotated[int, Query(ge=0, le=ID_MAX)] = 0) -> dict[str, Any]:
    """Studies, newest first (without their cells)."""
    return studies.list_studies(session, limit, offset)


@router.get("/{study_id}")
def read_study(study_id: int, session: SessionDep) -> dict[str, Any]:
    """The study, its status, progress and every cell's job and progress."""
    return studies.read_study(session, study_id)


@router.post("/{study_id}/cancel", dependencies=[WriteAuth],
             responses={404: {"description": "Study not found"}, 409: {"description": "study already finished"}})
def cancel_study(study_id: int, session: WriteSessionDep) -> dict[str, Any]:
    """Cancel every queued or running cell; finished cells keep their results."""
    before = studies.cancel_study(session.connection(), study_id=study_id) if 0 < study_id < ID_MAX else None
    session.commit()
    if before is None:
        raise HTTPException(404, "Study not found")
    if before in (Status.succeeded, Status.failed):
        raise HTTPException(409, f"study already {before.value}; nothing to cancel")
    return studies.read_study(session, study_id)


@router.delete("/{study_id}", status_code=204, dependencies=[WriteAuth])
def delete_study(study_id: int, session: WriteSessionDep, settings: SettingsDep) -> Response:
    """Delete the study, its cells' jobs and their files (running cells are stopped)."""
    studies.delete_study(session, settings.data_dir, study_id)
    return Response(status_code=204)


@router.get("/{study_id}/results")
def read_results(study_id: int, session: SessionDep) -> dict[str, Any]:
    """One record per cell with its axis values; a cell's numbers appear once its campaign has succeeded
    (``complete`` says whether every cell has)."""
    return studies.results(session, study_id)


@router.get("/{study_id}/results.csv", response_class=Response, responses={200: {"content": {"text/csv": {}}}})
def results_csv(study_id: int, session: SessionDep) -> Response:
    """The records as CSV: one row per cell, one column per axis, then the numbers."""
    res = studies.results(session, study_id)
    paths = [a["path"] for a in res["axes"]]
    keys = sorted({k for c in res["cells"] for k in c if k not in ("values", "index", "error", "dashboard_url")})
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(paths + keys)
    for c in res["cells"]:
        w.writerow([c["values"][p] for p in paths] + ["" if c.get(k) is None else c.get(k) for k in keys])
    return Response(buf.getvalue(), media_type="text/csv",
                    headers={"Content-Disposition": f'attachment; filename="study_{study_id}.csv"'})


@router.get("/{study_id}/results.nc", response_class=Response,
            responses={200: {"content": {"application/x-netcdf": {}}}})
def results_nc(study_id: int, session: SessionDep) -> Response:
    """The study as NetCDF-3: one dimension per axis (with units), NaN where a cell is not done yet;
    the same layout as ``liaison study --out FILE.nc``."""
    from liaison.dataset import netcdf_bytes

    return Response(netcdf_bytes(studies.dataset(session, study_id)), media_type="application/x-netcdf",
                    headers={"Content-Disposition": f'attachment; filename="study_{study_id}.nc"'})


# --- live events ---------------------------------------------------------------------------

def _poll(engine, study_id: int, after: int, keys: dict | None):
    """One read snapshot: (exists, status, changed cells [(event id, record)], summary, keys).
    The counts are read only when something changed (or on the first poll)."""
    with Session(engine, expire_on_commit=False) as session:
        study = session.get(Study, study_id)
        if study is None:
            return False, None, [], None, keys
        conn = session.connection()
        heads = studies.changed_heads(conn, study_id, after)
        status = summary = None
        if heads or keys is None:
            n = studies.counts(conn, study_id, study.mode)
            status = studies.study_status(n).value
            summary = {"study_id": study_id, "status": status, **studies.progress(n)}
        if keys is None:
            keys = {k.index: k for k in cell_keys([a["values"] for a in json.loads(study.axes_json)])}
        rows = studies.cell_records(session, study, heads, keys, studies.spec_of(study)) if heads else []
        session.rollback()
    # each cell event is encoded once here, in the pool, not once per client on the event loop
    rows = [(event_id, rec["cell"], format_sse_event(data_str=json.dumps(rec, default=str), event="cell",
                                                      id=str(event_id))) for event_id, rec in rows]
    return True, status, rows, summary, keys


class StudyFeed:
    """The live state of one study's cells, shared by all its SSE clients: one cheap poll per
    period however many clients watch (the changed cells since the last poll, and the counts
    only when some changed), never a read of every cell per client per poll.

    ``log`` holds (event id, cell index) in id order; a cell changed twice appears twice, and
    only its latest entry is sent (:meth:`after`). ``cells`` holds each cell's latest event,
    already encoded."""

    def __init__(self, engine, study_id: int, period: float):
        self.engine, self.study_id, self.period = engine, study_id, period
        self.head, self.ids, self.log = 0, [], []
        self.cells: dict[int, tuple[int, bytes]] = {}
        self.status: str | None = None
        self.summary: dict | None = None
        self.gone = False
        self.clients = 0
        self.changed = asyncio.Event()
        self.task: asyncio.Task | None = None

    async def run(self, registry: dict) -> None:
        keys = None
        try:
            while self.clients > 0:
                exists, status, rows, summary, keys = await run_in_threadpool(_poll, self.engine, self.study_id,
                                                                              self.head, keys)
                if not exists:
                    self.gone = True
                    return
                for event_id, index, chunk in rows:
                    self.cells[index] = (event_id, chunk)
                    self.ids.append(event_id)
                    self.log.append((event_id, index))
                    self.head = max(self.head, event_id)
                if summary is not None:
                    self.status, self.summary = status, summary
                self.changed.set()
                self.changed = asyncio.Event()
                if self.status in FINAL_WORDS and not rows:
                    return
                await asyncio.sleep(self.period)
        finally:
            registry.pop(self.study_id, None)
            self.changed.set()

    def after(self, cursor: int) -> list[tuple[int, bytes]]:
        """(event id, encoded ``cell`` event) of each cell changed after ``cursor``, in event-id order."""
        out = []
        for event_id, index in self.log[bisect.bisect_right(self.ids, cursor):]:
            if self.cells[index][0] == event_id:
                out.append(self.cells[index])
        return out

    @property
    def ended(self) -> bool:
        return self.task is not None and self.task.done()


def _feed(request: Request, study_id: int) -> StudyFeed:
    registry = request.app.state.__dict__.setdefault("study_feeds", {})
    feed = registry.get(study_id)
    if feed is None or feed.ended:
        feed = StudyFeed(request.app.state.engine, study_id, request.app.state.settings.sse_poll_s)
        registry[study_id] = feed
        feed.clients += 1
        feed.task = asyncio.create_task(feed.run(registry))
        return feed
    feed.clients += 1
    return feed


def _exists(engine, study_id: int) -> bool:
    with Session(engine) as session:
        return 0 < study_id < ID_MAX and session.get(Study, study_id) is not None


@router.get("/{study_id}/events", response_model=None,
            responses={200: {"content": {"text/event-stream": {}}}, 404: {"description": "Study not found"}})
async def study_events(request: Request, study_id: int,
                       last_event_id: Annotated[int | None, Header(ge=0, le=2**62)] = None,
                       after: Annotated[int | None, Query(ge=0, le=2**62, description="same as Last-Event-ID")] = None,
                       ) -> EventSourceResponse:
    """``cell`` events (a cell's job, status, progress and, once done, its numbers) as cells change,
    ``progress`` after each batch, and ``status`` when the study ends; a ``: ping`` comment every
    ``LIAISON_SSE_KEEPALIVE_S`` (15 s) while idle. Each ``cell`` event's id is the id of its job's
    latest event, so ``Last-Event-ID`` resumes where a client left off."""
    if not await run_in_threadpool(_exists, request.app.state.engine, study_id):
        raise HTTPException(404, "Study not found")
    feed = _feed(request, study_id)
    keepalive = request.app.state.settings.sse_keepalive_s
    return EventSourceResponse(_stream(request, feed, last_event_id or after or 0, keepalive),
                               headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


async def _stream(request: Request, feed: StudyFeed, cursor: int, keepalive_s: float):
    first, last_sent = True, time.monotonic()
    try:
        while True:
            changed = feed.changed
            rows = feed.after(cursor)
            if rows:
                chunks = ([RETRY] if first else []) + [chunk for _, chunk in rows]
                cursor = rows[-1][0]
                chunks.append(format_sse_event(data_str=json.dumps(feed.summary), event="progress"))
                first, last_sent = False, time.monotonic()
                yield b"".join(chunks)
                continue
            if feed.status in FINAL_WORDS:
                yield format_sse_event(data_str=json.dumps({"study_id": feed.study_id, "status": feed.status}),
                                       event="status", id=str(cursor))
                return
            if feed.gone or (feed.ended and not feed.after(cursor)) or await request.is_disconnected():
                return
            if await idle_until_change(changed, feed.period, last_sent, keepalive_s):
                yield KEEPALIVE_COMMENT
                last_sent = time.monotonic()
    finally:
        feed.clients -= 1
