"""Design studies in the service: a study row groups ordinary jobs, one per cell.

A cell's campaign is an ordinary job (its scenario with the study's trials and seed),
whose trials are ordinary tasks of the durable queue: local workers or Dask claim
them, a killed worker's trial is re-claimed after its lease, a restarted server
carries on, all as for any job. The study adds no state machine of its own: its
status and progress are read from its cells' jobs (:func:`study_status`), and
cancelling it cancels every cell's job in one transaction.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import Connection, bindparam, text
from sqlmodel import Session, select

from app import lifecycle, storage
from app.lifecycle import Status
from app.models import Job
from app.study_models import Study, StudyCell
from app.views import get_or_404
from liaison.study import Cell, CellKey, StudySpec, axis_units, campaign_record, cell_keys, records_json, study_dataset


# --- writing -------------------------------------------------------------------------------

def prepare_cells(spec: StudySpec, cells: list[Cell]) -> list[lifecycle.PreparedJob]:
    """Each cell's job row values (canonical JSON, sha256), computed before the write lock."""
    return [lifecycle.prepare_job(c.scenario, bound=spec.mode == "bounds") for c in cells]


def insert_study(conn: Connection, *, spec: StudySpec, cells: list[Cell], preset: str | None,
                 engine_version: str, prepared: list[lifecycle.PreparedJob] | None = None) -> int:
    """Insert the study, one queued job per cell (trials and aggregate tasks, or one bound task)
    and the links, with one ``executemany`` per table (10,000 cells: well under a second)."""
    grids = []
    for k in range(len(spec.axes)):
        by_index = {c.ijk[k]: c.values[k] for c in cells}
        grids.append([by_index[i] for i in range(len(by_index))])
    axes = [{"path": a.path, "values": g, "units": axis_units(a.path)} for a, g in zip(spec.axes, grids)]
    prepared = prepare_cells(spec, cells) if prepared is None else prepared
    study_id = conn.execute(
        text("INSERT INTO study (name, mode, trials, seed, spec_json, axes_json, cells_total, cancel_requested, "
             "created_at) VALUES (:n, :m, :t, :s, :spec, :axes, :c, 0, :now) RETURNING id"),
        {"n": spec.name, "m": spec.mode, "t": spec.trials, "s": spec.seed, "spec": spec.model_dump_json(),
         "axes": lifecycle.dumps(axes), "c": len(cells), "now": lifecycle.db_now()}).scalar_one()
    job_ids = lifecycle.insert_prepared(conn, prepared, preset=preset, engine_version=engine_version,
                                        bound=spec.mode == "bounds")
    conn.exec_driver_sql("INSERT INTO study_cell (study_id, cell_index, job_id, values_json) VALUES (?, ?, ?, ?)",
                         [(study_id, c.index, j, lifecycle.dumps(list(c.values))) for c, j in zip(cells, job_ids)])
    return study_id


def cancel_study(conn: Connection, *, study_id: int) -> Status | None:
    """Cancel every queued or running cell of the study (set-based: 10,000 cells in well
    under a second). Returns None if there is no such study, else ``running`` if some cell
    was still queued or running, or the final status of the cells that had all ended (then
    nothing changes)."""
    if conn.execute(text("SELECT 1 FROM study WHERE id = :s"), {"s": study_id}).one_or_none() is None:
        return None
    before = study_status(counts(conn, study_id))
    if before in lifecycle.FINAL:
        return before
    conn.execute(text("UPDATE study SET cancel_requested = 1 WHERE id = :s"), {"s": study_id})
    lifecycle.cancel_jobs_of_study(conn, study_id=study_id)
    return Status.running


def cell_job_of(conn: Connection, job_id: int) -> tuple[int, int] | None:
    """(study id, cell index) if job ``job_id`` is a study's cell, else None."""
    row = conn.execute(text("SELECT study_id, cell_index FROM study_cell WHERE job_id = :j"), {"j": job_id}).first()
    return None if row is None else (row.study_id, row.cell_index)


def delete_study(session: Session, data_dir, study_id: int) -> None:
    """Delete the study, its cells' jobs (tasks, events) and their files."""
    study = get_or_404(session, Study, study_id, "Study")
    job_ids = [c.job_id for c in session.exec(select(StudyCell).where(StudyCell.study_id == study_id)).all()
               if c.job_id is not None]
    conn = session.connection()
    for job_id in job_ids:
        conn.execute(text("DELETE FROM job WHERE id = :j"), {"j": job_id})
    session.delete(study)
    session.commit()
    for job_id in job_ids:
        storage.remove_job_files(data_dir, job_id)


# --- reading -------------------------------------------------------------------------------

@dataclass(frozen=True)
class CellState:
    """A cell and its job (a :class:`Job`, or a plain SQL row with the same columns; None if deleted)."""

    key: CellKey
    job: Job | None
    mode: str = "monte_carlo"

    @property
    def status(self) -> Status:
        return Status(self.job.status) if self.job is not None else Status.cancelled

    def info(self) -> dict[str, Any]:
        j = self.job
        return {"job_id": None if j is None else j.id, "status": self.status.value,
                "trials_done": 0 if j is None else j.trials_done, "trials_total": 0 if j is None else j.trials,
                "error": None if j is None else j.error, "dashboard_url": None if j is None else f"/jobs/{j.id}"}

    def record(self) -> dict[str, Any]:
        j = self.job
        if j is None or j.status != Status.succeeded.value or not j.summary_json:
            return {}
        summary = json.loads(j.summary_json)
        rec = dict(summary) if self.mode == "bounds" else campaign_record(summary)
        rec["wall_time_s"] = _seconds(j.started_at, j.finished_at)
        return rec


def _seconds(start: datetime | str | None, end: datetime | str | None) -> float | None:
    """Seconds from ``start`` to ``end`` (datetimes, or SQLite's stored text of them)."""
    if start is None or end is None:
        return None
    start, end = (datetime.fromisoformat(v) if isinstance(v, str) else v for v in (start, end))
    return max(0.0, (end - start).total_seconds())


def spec_of(study: Study) -> StudySpec:
    return StudySpec.model_validate_json(study.spec_json)


def cells_of(session: Session, study: Study) -> list[CellState]:
    grids = [a["values"] for a in json.loads(study.axes_json)]
    keys = {k.index: k for k in cell_keys(grids)}
    rows = session.exec(select(StudyCell, Job).join(Job, Job.id == StudyCell.job_id, isouter=True)
                        .where(StudyCell.study_id == study.id).order_by(StudyCell.cell_index)).all()
    return [CellState(key=keys[c.cell_index], job=j, mode=study.mode) for c, j in rows]


@dataclass(frozen=True)
class Counts:
    """A study's cells by their job's status (a deleted job counts as cancelled), and trials."""

    by_status: dict[Status, int]
    trials_done: int
    trials_total: int
    mode: str = "monte_carlo"

    def __getitem__(self, status: Status) -> int:
        return self.by_status.get(status, 0)

    @property
    def cells(self) -> int:
        return sum(self.by_status.values())


def counts(conn: Connection, study_id: int, mode: str = "monte_carlo") -> Counts:
    """One GROUP BY over the study's cells (no per-cell rows in Python)."""
    rows = conn.execute(text("SELECT j.status AS status, COUNT(*) AS n, COALESCE(SUM(j.trials_done), 0) AS done, "
                             "COALESCE(SUM(j.trials), 0) AS total FROM study_cell c LEFT JOIN job j ON j.id = c.job_id "
                             "WHERE c.study_id = :s GROUP BY j.status"), {"s": study_id}).all()
    by_status: dict[Status, int] = {}
    for r in rows:
        st = Status(r.status) if r.status is not None else Status.cancelled
        by_status[st] = by_status.get(st, 0) + r.n
    return Counts(by_status, sum(r.done for r in rows), sum(r.total for r in rows), mode)


def counts_of(cells: list[CellState], mode: str = "monte_carlo") -> Counts:
    by_status: dict[Status, int] = {}
    for c in cells:
        by_status[c.status] = by_status.get(c.status, 0) + 1
    return Counts(by_status, sum(c.info()["trials_done"] for c in cells), sum(c.info()["trials_total"] for c in cells),
                  mode)


def study_status(n: Counts) -> Status:
    """Queued until a cell starts, running while any cell is queued or running; once every
    cell has ended: failed if one failed, cancelled if one was cancelled (or its job
    deleted), else succeeded. A study is never final while one of its cells still runs."""
    active = n[Status.queued] + n[Status.running]
    if active:
        return Status.queued if n[Status.queued] == n.cells else Status.running
    if n[Status.failed]:
        return Status.failed
    if n[Status.cancelled]:
        return Status.cancelled
    return Status.succeeded


def progress(n: Counts) -> dict[str, Any]:
    # a bounds-only cell has no trials: it counts as one unit of work
    bounds = n.mode == "bounds"
    done = n[Status.succeeded]
    trials_done, trials_total = (done, n.cells) if bounds else (n.trials_done, n.trials_total)
    return {"cells_done": done, "cells_total": n.cells, "trials_done": trials_done, "trials_total": trials_total,
            "fraction": trials_done / trials_total if trials_total else 0.0}


def links(study_id: int) -> dict[str, str]:
    base = f"/api/studies/{study_id}"
    return {"self": base, "events": f"{base}/events", "results": f"{base}/results", "results_nc": f"{base}/results.nc",
            "results_csv": f"{base}/results.csv", "cancel": f"{base}/cancel", "dashboard": f"/studies/{study_id}"}


_CELL_ROWS = ("SELECT c.cell_index, j.id, j.status, j.trials_done, j.trials, j.error FROM study_cell c "
              "LEFT JOIN job j ON j.id = c.job_id WHERE c.study_id = :s ORDER BY c.cell_index")


def cell_infos(conn: Connection, study: Study) -> list[dict[str, Any]]:
    """Every cell's place, axis values, job and progress (:meth:`CellState.info`), from one
    plain SQL read (10,000 cells: a fraction of the ORM's time)."""
    axes = json.loads(study.axes_json)
    paths = [a["path"] for a in axes]
    keys = cell_keys([a["values"] for a in axes])
    out = []
    for r in conn.execute(text(_CELL_ROWS), {"s": study.id}).all():
        k = keys[r.cell_index]
        gone = r.id is None
        out.append({"cell": k.index, "index": list(k.ijk), "values": dict(zip(paths, k.values)),
                    "job_id": r.id, "status": Status.cancelled.value if gone else r.status,
                    "trials_done": 0 if gone else r.trials_done, "trials_total": 0 if gone else r.trials,
                    "error": r.error, "dashboard_url": None if gone else f"/jobs/{r.id}"})
    return out


def study_public(session: Session, study: Study, with_cells: bool = True) -> dict[str, Any]:
    """The study's JSON: its status and progress from one GROUP BY, its cells (if asked) from
    one plain SQL read."""
    axes = json.loads(study.axes_json)
    n = counts(session.connection(), study.id, study.mode)
    out = {"id": study.id, "name": study.name, "mode": study.mode, "trials": study.trials, "seed": study.seed,
           "axes": axes, "shape": [len(a["values"]) for a in axes],
           "status": study_status(n).value, "cancel_requested": bool(study.cancel_requested),
           "progress": progress(n), "created_at": study.created_at, "dashboard_url": f"/studies/{study.id}",
           "links": links(study.id)}
    if with_cells:
        out["cells"] = cell_infos(session.connection(), study)
    return out


def read_study(session: Session, study_id: int) -> dict[str, Any]:
    return study_public(session, get_or_404(session, Study, study_id, "Study"))


def list_studies(session: Session, limit: int, offset: int) -> dict[str, Any]:
    from sqlmodel import func

    total = session.exec(select(func.count()).select_from(Study)).one()
    rows = session.exec(select(Study).order_by(Study.id.desc()).offset(offset).limit(limit)).all()
    return {"items": [study_public(session, s, with_cells=False) for s in rows], "total": total, "limit": limit,
            "offset": offset}


def results(session: Session, study_id: int) -> dict[str, Any]:
    """One record per cell with its axis values, its job and (once it has succeeded) its numbers."""
    study = get_or_404(session, Study, study_id, "Study")
    cells = cells_of(session, study)
    spec = spec_of(study)
    records = {c.key.index: c.record() for c in cells}
    extra = {c.key.index: c.info() for c in cells}
    return {"study_id": study.id, "name": study.name, "mode": study.mode, "trials": study.trials, "seed": study.seed,
            "axes": json.loads(study.axes_json), "status": study_status(counts_of(cells, study.mode)).value,
            "complete": all(c.status is Status.succeeded for c in cells),
            "cells": records_json(spec, [c.key for c in cells], records, extra)}


def dataset(session: Session, study_id: int):
    study = get_or_404(session, Study, study_id, "Study")
    cells = cells_of(session, study)
    records = {c.key.index: c.record() for c in cells}
    extra = {c.key.index: c.info() for c in cells}
    return study_dataset(spec_of(study), [c.key for c in cells], records, extra)


def changed_heads(conn: Connection, study_id: int, after: int) -> dict[int, int]:
    """{job id: its latest non-step event id} of the study's cells with such an event after ``after``."""
    return dict(conn.execute(
        text("SELECT e.job_id, MAX(e.id) FROM event e JOIN study_cell c ON c.job_id = e.job_id "
             "WHERE c.study_id = :s AND e.id > :a AND e.type != 'step' GROUP BY e.job_id"),
        {"s": study_id, "a": after}).all())


CHUNK = 900  # ids per IN (...) (SQLite's default limit of bound parameters is 999 on old builds)


_CHANGED_CELLS = ("SELECT c.cell_index, j.id, j.status, j.trials_done, j.trials, j.error, j.summary_json, "
                  "j.started_at, j.finished_at FROM study_cell c JOIN job j ON j.id = c.job_id "
                  "WHERE c.study_id = :s AND c.job_id IN :ids")


def cell_records(session: Session, study: Study, heads: dict[int, int], keys: dict[int, CellKey],
                 spec: StudySpec) -> list[tuple[int, dict]]:
    """(event id, cell record) of the cells whose jobs are in ``heads``, in event-id order
    (plain SQL rows: a 10,000-cell study's first poll reads them all)."""
    out = []
    job_ids = sorted(heads)
    conn = session.connection()
    sql = text(_CHANGED_CELLS).bindparams(bindparam("ids", expanding=True))
    for k in range(0, len(job_ids), CHUNK):
        for row in conn.execute(sql, {"s": study.id, "ids": job_ids[k:k + CHUNK]}).all():
            c = CellState(key=keys[row.cell_index], job=row, mode=study.mode)
            out.append((heads[row.id], {"cell": c.key.index, "index": list(c.key.ijk), "values": c.key.coords(spec),
                                        **c.info(), **c.record()}))
    out.sort(key=lambda r: r[0])
    return out
