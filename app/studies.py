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

from sqlalchemy import Connection, text
from sqlmodel import Session, select

from app import lifecycle, storage
from app.lifecycle import Status
from app.models import Job
from app.study_models import Study, StudyCell
from app.views import get_or_404
from liaison.study import Cell, CellKey, StudySpec, axis_units, campaign_record, cell_keys, records_json, study_dataset


# --- writing -------------------------------------------------------------------------------

def insert_study(conn: Connection, *, spec: StudySpec, cells: list[Cell], preset: str | None,
                 engine_version: str) -> int:
    """Insert the study, one queued job per cell (trials and aggregate tasks) and the links."""
    grids = []
    for k in range(len(spec.axes)):
        by_index = {c.ijk[k]: c.values[k] for c in cells}
        grids.append([by_index[i] for i in range(len(by_index))])
    axes = [{"path": a.path, "values": g, "units": axis_units(a.path)} for a, g in zip(spec.axes, grids)]
    study_id = conn.execute(
        text("INSERT INTO study (name, mode, trials, seed, spec_json, axes_json, cells_total, cancel_requested, "
             "created_at) VALUES (:n, :m, :t, :s, :spec, :axes, :c, 0, :now) RETURNING id"),
        {"n": spec.name, "m": spec.mode, "t": spec.trials, "s": spec.seed, "spec": spec.model_dump_json(),
         "axes": lifecycle.dumps(axes), "c": len(cells), "now": lifecycle.db_now()}).scalar_one()
    for cell in cells:
        if spec.mode == "bounds":
            job_id = lifecycle.insert_bound_job(conn, scenario=cell.scenario, preset=preset,
                                                engine_version=engine_version)
        else:
            job_id = lifecycle.insert_job(conn, scenario=cell.scenario, preset=preset, scenario_id=None,
                                          engine_version=engine_version)
        conn.execute(text("INSERT INTO study_cell (study_id, cell_index, job_id, values_json) VALUES (:s, :i, :j, :v)"),
                     {"s": study_id, "i": cell.index, "j": job_id, "v": lifecycle.dumps(list(cell.values))})
    return study_id


def cancel_study(conn: Connection, *, study_id: int) -> Status | None:
    """Cancel every queued or running cell of the study. Returns None if there is no such
    study, else ``running`` if some cell was still queued or running, or the final status
    of the cells that had all ended (then nothing changes)."""
    if conn.execute(text("SELECT 1 FROM study WHERE id = :s"), {"s": study_id}).one_or_none() is None:
        return None
    ended = conn.execute(text("SELECT j.status FROM study_cell c JOIN job j ON j.id = c.job_id WHERE c.study_id = :s"),
                         {"s": study_id}).scalars().all()
    if all(Status(w) in lifecycle.FINAL for w in ended):
        words = set(ended)
        return Status.failed if Status.failed.value in words else (
            Status.cancelled if Status.cancelled.value in words else Status.succeeded)
    conn.execute(text("UPDATE study SET cancel_requested = 1 WHERE id = :s"), {"s": study_id})
    rows = conn.execute(text("SELECT c.job_id FROM study_cell c JOIN job j ON j.id = c.job_id WHERE c.study_id = :s "
                             "AND j.status IN (:queued, :running) ORDER BY c.cell_index"),
                        {"s": study_id, "queued": Status.queued.value, "running": Status.running.value}).all()
    for r in rows:
        lifecycle.cancel_job(conn, job_id=r.job_id)
    return Status.running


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


def _seconds(start: datetime | None, end: datetime | None) -> float | None:
    return None if start is None or end is None else max(0.0, (end - start).total_seconds())


def spec_of(study: Study) -> StudySpec:
    return StudySpec.model_validate_json(study.spec_json)


def cells_of(session: Session, study: Study) -> list[CellState]:
    grids = [a["values"] for a in json.loads(study.axes_json)]
    keys = {k.index: k for k in cell_keys(grids)}
    rows = session.exec(select(StudyCell, Job).join(Job, Job.id == StudyCell.job_id, isouter=True)
                        .where(StudyCell.study_id == study.id).order_by(StudyCell.cell_index)).all()
    return [CellState(key=keys[c.cell_index], job=j, mode=study.mode) for c, j in rows]


def study_status(study: Study, cells: list[CellState]) -> Status:
    """Failed if a cell failed; cancelled if cancelled (as a whole, or a cell); succeeded when
    every cell has; running once any cell has started; else queued."""
    statuses = {c.status for c in cells}
    if Status.failed in statuses:
        return Status.failed
    if Status.cancelled in statuses or (study.cancel_requested and statuses != {Status.succeeded}):
        return Status.cancelled
    if statuses == {Status.succeeded}:
        return Status.succeeded
    if Status.running in statuses or Status.succeeded in statuses:
        return Status.running
    return Status.queued


def progress(cells: list[CellState]) -> dict[str, Any]:
    done = sum(c.status is Status.succeeded for c in cells)
    # a bounds-only cell has no trials: it counts as one unit of work
    trials_done = sum(c.info()["trials_done"] if c.mode != "bounds" else int(c.status is Status.succeeded) for c in cells)
    trials_total = sum(c.info()["trials_total"] if c.mode != "bounds" else 1 for c in cells)
    return {"cells_done": done, "cells_total": len(cells), "trials_done": trials_done, "trials_total": trials_total,
            "fraction": trials_done / trials_total if trials_total else 0.0}


def links(study_id: int) -> dict[str, str]:
    base = f"/api/studies/{study_id}"
    return {"self": base, "events": f"{base}/events", "results": f"{base}/results", "results_nc": f"{base}/results.nc",
            "results_csv": f"{base}/results.csv", "cancel": f"{base}/cancel", "dashboard": f"/studies/{study_id}"}


def study_public(session: Session, study: Study, with_cells: bool = True) -> dict[str, Any]:
    cells = cells_of(session, study)
    out = {"id": study.id, "name": study.name, "mode": study.mode, "trials": study.trials, "seed": study.seed,
           "axes": json.loads(study.axes_json), "shape": [len(a["values"]) for a in json.loads(study.axes_json)],
           "status": study_status(study, cells).value, "cancel_requested": bool(study.cancel_requested),
           "progress": progress(cells), "created_at": study.created_at, "dashboard_url": f"/studies/{study.id}",
           "links": links(study.id)}
    if with_cells:
        spec = spec_of(study)
        out["cells"] = [{"cell": c.key.index, "index": list(c.key.ijk), "values": c.key.coords(spec), **c.info()}
                        for c in cells]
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
            "axes": json.loads(study.axes_json), "status": study_status(study, cells).value,
            "complete": all(c.status is Status.succeeded for c in cells),
            "cells": records_json(spec, [c.key for c in cells], records, extra)}


def dataset(session: Session, study_id: int):
    study = get_or_404(session, Study, study_id, "Study")
    cells = cells_of(session, study)
    records = {c.key.index: c.record() for c in cells}
    extra = {c.key.index: c.info() for c in cells}
    return study_dataset(spec_of(study), [c.key for c in cells], records, extra)


def changes(session: Session, study_id: int, after: int) -> tuple[str | None, list[tuple[int, dict]]]:
    """The study's status and its cells whose job has a non-step event newer than ``after``,
    as (event id, cell record) in the order of those ids (the SSE cursor)."""
    study = session.get(Study, study_id)
    if study is None:
        return None, []
    heads = dict(session.connection().execute(
        text("SELECT e.job_id, MAX(e.id) FROM event e JOIN study_cell c ON c.job_id = e.job_id "
             "WHERE c.study_id = :s AND e.type != 'step' GROUP BY e.job_id"), {"s": study_id}).all())
    cells = cells_of(session, study)
    spec = spec_of(study)
    out = []
    for c in cells:
        head = heads.get(c.job.id if c.job is not None else -1, 0)
        if head > after:
            out.append((head, {"cell": c.key.index, "index": list(c.key.ijk), "values": c.key.coords(spec),
                               **c.info(), **c.record()}))
    out.sort(key=lambda r: r[0])
    return study_status(study, cells).value, out

