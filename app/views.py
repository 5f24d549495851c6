"""The read models the API serves: a job (with its scenario), a trial (with its series),
the stored results and the files behind the exports.

Routes call these and return what they give. Lookups that miss raise
:class:`NotFound`, a result asked for too early :class:`NotReady` (409), a stored file
that is missing or does not match its sha256 :class:`Gone` (410); ``app.main`` turns
them into HTTP answers.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from sqlmodel import Session, func, select

from app import exports, lifecycle, storage
from app.lifecycle import Kind, Status
from app.models import Job, JobPublic, JobsPublic, Progress, ScenarioPublic, ScenarioRecord, Task, TrialPublic
from liaison.scenario import Scenario
from liaison.upgrade import upgrade_scenario

ID_MAX = 2**62  # larger ids cannot exist (SQLite integers are 64-bit)
T = TypeVar("T")


class NotFound(LookupError):
    """404: ``what`` does not exist."""


class NotReady(RuntimeError):
    """409: the resource exists but its data do not yet (or any more)."""


class Gone(RuntimeError):
    """410: a stored file is missing or does not match its sha256."""


def get_or_404(session: Session, model: type[T], id_: int, what: str) -> T:
    """The row of ``model`` with primary key ``id_``, or :class:`NotFound` ("Job not found")."""
    row = session.get(model, id_) if 0 < id_ < ID_MAX else None
    if row is None:
        raise NotFound(f"{what} not found")
    return row


# --- jobs ---------------------------------------------------------------------------------

def job_links(job_id: int) -> dict[str, str]:
    base = f"/api/jobs/{job_id}"
    return {"self": base, "events": f"{base}/events", "results": f"{base}/results", "trials": f"{base}/trials",
            "scenario": f"{base}/scenario", "results_csv": f"{base}/results.csv",
            "results_npz": f"{base}/results.npz", "results_nc": f"{base}/results.nc",
            "figures": f"{base}/figures", "cancel": f"{base}/cancel",
            "dashboard": f"/jobs/{job_id}"}


def job_public(job: Job, storage_error: str | None = None) -> JobPublic:
    return JobPublic(
        id=job.id, name=job.name, preset=job.preset, trials=job.trials, seed=job.seed,
        engine_version=job.engine_version, scenario_sha256=job.scenario_sha256, status=Status(job.status),
        scenario_id=job.scenario_id,
        progress=Progress(trials_done=job.trials_done, trials_total=job.trials,
                          fraction=job.trials_done / job.trials if job.trials else 0.0),
        cancel_requested=job.cancel_requested, error=job.error, storage_error=storage_error,
        summary=json.loads(job.summary_json) if job.summary_json else None,
        created_at=job.created_at, started_at=job.started_at, finished_at=job.finished_at,
        dashboard_url=f"/jobs/{job.id}", links=job_links(job.id),
    )


def read_job(session: Session, job_id: int) -> JobPublic:
    job = get_or_404(session, Job, job_id, "Job")
    waiting = lifecycle.pending_storage_errors(session.connection(), [job.id])
    return job_public(job, waiting.get(job.id))


def list_jobs(session: Session, status: Status | None, limit: int, offset: int) -> JobsPublic:
    query, count = select(Job), select(func.count()).select_from(Job)
    if status is not None:
        query, count = query.where(Job.status == status.value), count.where(Job.status == status.value)
    total = session.exec(count).one()
    jobs = session.exec(query.order_by(Job.id.desc()).offset(offset).limit(limit)).all()
    waiting = lifecycle.pending_storage_errors(session.connection(), [j.id for j in jobs])
    return JobsPublic(items=[job_public(j, waiting.get(j.id)) for j in jobs], total=total, limit=limit, offset=offset)


def job_scenario(session: Session, job_id: int) -> dict[str, Any]:
    """The exact scenario the job runs (its own canonical copy, with its trials and seed; one
    stored in an older shape of the settings is shown in today's, :mod:`liaison.upgrade`)."""
    return upgrade_scenario(json.loads(get_or_404(session, Job, job_id, "Job").scenario_json))


# --- scenarios ------------------------------------------------------------------------------

def scenario_public(rec: ScenarioRecord) -> ScenarioPublic:
    content = upgrade_scenario(json.loads(rec.content))  # (stored in an older shape: shown in today's)
    return ScenarioPublic(id=rec.id, name=rec.name, sha256=rec.sha256, created_at=rec.created_at,
                          hypothesis_count=Scenario.model_validate(content).hypothesis_count, scenario=content)


# --- results --------------------------------------------------------------------------------

def verified_bytes(data_dir: Path, rel: str | None, sha: str | None, what: str) -> bytes:
    try:
        return storage.read_verified(data_dir, rel, sha)
    except storage.IntegrityError as exc:
        raise Gone(f"{what} unavailable: {exc}") from None


def results(session: Session, data_dir: Path, job_id: int) -> dict:
    """The aggregate results JSON of a succeeded job (``summary``, ``metrics``, ``trials``)."""
    job = get_or_404(session, Job, job_id, "Job")
    if job.status != Status.succeeded.value:
        raise NotReady(f"job is {job.status}; results exist once it has succeeded")
    return json.loads(verified_bytes(data_dir, job.results_path, job.results_sha256, "results are"))


def trial_loaders(session: Session, data_dir: Path, job_id: int, verify_first: bool = False):
    """[(index, load)] of a succeeded job's trials; ``load()`` reads one trial's arrays.

    ``verify_first``: check every trial file against its sha256 now (410 if one is missing or
    damaged), for a streamed download that must not break off after its 200 has been sent."""
    results(session, data_dir, job_id)  # 404 / 409 / 410 first
    files = lifecycle.trial_files(session.connection(), job_id=job_id)
    if verify_first:
        for index, rel, sha in files:
            try:
                storage.verify(data_dir, rel, sha)
            except storage.IntegrityError as exc:
                raise Gone(f"trial data unavailable: trial {index}: {exc}") from None
    return [(index, lambda rel=rel, sha=sha: trial_arrays(data_dir, rel, sha)) for index, rel, sha in files]


def trial_arrays(data_dir: Path, rel: str | None, sha: str | None) -> dict[str, np.ndarray]:
    return storage.load_npz(verified_bytes(data_dir, rel, sha, "trial data"))


# --- trials ---------------------------------------------------------------------------------

def trial_task(session: Session, job_id: int, index: int) -> Task:
    get_or_404(session, Job, job_id, "Job")
    task = session.exec(select(Task).where(Task.job_id == job_id, Task.kind == Kind.trial.value,
                                           Task.trial_index == index)).first() if 0 <= index < ID_MAX else None
    if task is None:
        raise NotFound("Trial not found")
    return task


def succeeded_trial(session: Session, job_id: int, index: int) -> Task:
    task = trial_task(session, job_id, index)
    if task.status != Status.succeeded.value:
        raise NotReady(f"trial {index} is {task.status}; its data exist once it has succeeded")
    return task


def trial_public(task: Task) -> TrialPublic:
    base = f"/api/jobs/{task.job_id}/trials/{task.trial_index}"
    return TrialPublic(index=task.trial_index, status=Status(task.status), attempts=task.attempts,
                       summary=json.loads(task.summary_json) if task.summary_json else None, error=task.error,
                       started_at=task.started_at, finished_at=task.finished_at, npz_sha256=task.npz_sha256,
                       links={"self": base, "csv": f"{base}.csv", "npz": f"{base}.npz"})


def list_trials(session: Session, job_id: int) -> list[TrialPublic]:
    get_or_404(session, Job, job_id, "Job")
    tasks = session.exec(select(Task).where(Task.job_id == job_id, Task.kind == Kind.trial.value)
                         .order_by(Task.trial_index)).all()
    return [trial_public(t) for t in tasks]


def trial_with_series(session: Session, data_dir: Path, job_id: int, index: int) -> dict[str, Any]:
    """A trial's status and summary and, once it has succeeded, its full time series."""
    task = trial_task(session, job_id, index)
    out = trial_public(task).model_dump(mode="json")
    out["series"] = None
    if task.status == Status.succeeded.value:
        arrays = trial_arrays(data_dir, task.npz_path, task.npz_sha256)
        out["series"] = {k: exports.jsonable(v) for k, v in arrays.items()}
    return out
