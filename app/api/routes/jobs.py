"""Monte Carlo jobs: create, list, read, cancel, delete, and their results."""

from __future__ import annotations

import csv
import io
import json
import math
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, HTTPException, Query, Response
from fastapi.exceptions import RequestValidationError
from sqlmodel import Session, func, select

from app import crud, storage
from app.api.deps import SessionDep, SettingsDep, WriteAuth, WriteSessionDep
from app.api.routes.scenarios import upsert_scenario, validate_scenario
from app.models import (Job, JobCreate, JobPublic, JobsPublic, Progress, ScenarioRecord, Status, Task,
                        TrialPublic)
from liaison.scenario import BudgetError, check_budget, get_preset

router = APIRouter(prefix="/api/jobs", tags=["jobs"])
ID_MAX = 2**62  # larger ids cannot exist (SQLite integers are 64-bit)


def job_links(job_id: int) -> dict[str, str]:
    base = f"/api/jobs/{job_id}"
    return {"self": base, "events": f"{base}/events", "results": f"{base}/results", "trials": f"{base}/trials",
            "results_csv": f"{base}/results.csv", "results_npz": f"{base}/results.npz",
            "results_nc": f"{base}/results.nc", "cancel": f"{base}/cancel",
            "dashboard": f"/jobs/{job_id}"}


def to_public(job: Job) -> JobPublic:
    return JobPublic(
        id=job.id, name=job.name, preset=job.preset, trials=job.trials, seed=job.seed,
        engine_version=job.engine_version, scenario_sha256=job.scenario_sha256, status=Status(job.status),
        scenario_id=job.scenario_id,
        progress=Progress(trials_done=job.trials_done, trials_total=job.trials,
                          fraction=job.trials_done / job.trials if job.trials else 0.0),
        cancel_requested=job.cancel_requested, error=job.error,
        summary=json.loads(job.summary_json) if job.summary_json else None,
        created_at=job.created_at, started_at=job.started_at, finished_at=job.finished_at,
        dashboard_url=f"/jobs/{job.id}", links=job_links(job.id),
    )


def get_job_or_404(session: Session, job_id: int) -> Job:
    job = session.get(Job, job_id) if 0 < job_id < ID_MAX else None
    if job is None:
        raise HTTPException(404, "Job not found")
    return job


def _field_error(field: str, msg: str, type_: str = "value_error") -> RequestValidationError:
    return RequestValidationError([{"type": type_, "loc": ("body", field), "msg": msg, "input": None}])


# --- create / list / read ------------------------------------------------------------

@router.post("", status_code=201, response_model=JobPublic, dependencies=[WriteAuth],
             responses={404: {"description": "scenario_id not found"}})
def create_job(body: JobCreate, session: WriteSessionDep, settings: SettingsDep) -> JobPublic:
    """Queue a job from a preset, an inline scenario or a stored scenario.

    ``{"preset": "vesta-j2", "trials": 2, "seed": 7}`` is the smallest useful body.
    A job over the compute budget (trials x hypotheses x steps) gets 422.
    """
    import liaison

    scenario_id = None
    if body.preset is not None:
        base = get_preset(body.preset)
    elif body.scenario is not None:
        base = body.scenario
    else:
        rec = session.get(ScenarioRecord, body.scenario_id) if body.scenario_id < ID_MAX else None
        if rec is None:
            raise HTTPException(404, "Scenario not found")
        base, scenario_id = validate_scenario(json.loads(rec.content)), rec.id
    trials = base.trials if body.trials is None else body.trials
    if trials > settings.max_trials:
        raise _field_error("trials", f"at most {settings.max_trials} trials per job (LIAISON_MAX_TRIALS)",
                           "less_than_equal")
    seed = base.seed if body.seed is None else body.seed
    scenario = validate_scenario({**base.model_dump(mode="json"), "trials": trials, "seed": seed})
    try:
        check_budget(scenario, trials=trials, budget=settings.budget_hypothesis_steps)
    except BudgetError as exc:
        raise _field_error("trials", f"{exc} (LIAISON_BUDGET_HYPOTHESIS_STEPS)", "budget_exceeded") from None
    if body.scenario is not None:
        scenario_id = upsert_scenario(session, body.scenario)[0].id
    job_id = crud.insert_job(session.connection(), scenario=scenario, preset=body.preset, scenario_id=scenario_id,
                             engine_version=liaison.__version__)
    public = to_public(session.get(Job, job_id))
    session.commit()  # last: no write transaction may outlive the handler (its teardown waits for a thread)
    return public


@router.get("", response_model=JobsPublic)
def list_jobs(session: SessionDep, status: Annotated[Status | None, Query(description="only jobs in this status")] = None,
              limit: Annotated[int, Query(ge=1, le=500)] = 50,
              offset: Annotated[int, Query(ge=0, le=ID_MAX)] = 0) -> JobsPublic:
    """Jobs, newest first, optionally filtered by status; paged with ``limit``/``offset``."""
    query, count = select(Job), select(func.count()).select_from(Job)
    if status is not None:
        query, count = query.where(Job.status == status.value), count.where(Job.status == status.value)
    total = session.exec(count).one()
    jobs = session.exec(query.order_by(Job.id.desc()).offset(offset).limit(limit)).all()
    return JobsPublic(items=[to_public(j) for j in jobs], total=total, limit=limit, offset=offset)


@router.get("/{job_id}", response_model=JobPublic)
def read_job(job_id: int, session: SessionDep) -> JobPublic:
    return to_public(get_job_or_404(session, job_id))


@router.post("/{job_id}/cancel", response_model=JobPublic, dependencies=[WriteAuth],
             responses={404: {"description": "Job not found"}, 409: {"description": "job already finished"}})
def cancel_job(job_id: int, session: WriteSessionDep) -> JobPublic:
    """Cancel a queued or running job. A running trial stops within a few seconds."""
    if not 0 < job_id < ID_MAX:
        raise HTTPException(404, "Job not found")
    before = crud.cancel_job(session.connection(), job_id=job_id)
    public = to_public(session.get(Job, job_id)) if before is not None else None
    session.commit()
    if public is None:
        raise HTTPException(404, "Job not found")
    if before in (Status.succeeded.value, Status.failed.value):
        raise HTTPException(409, f"job already {before}; nothing to cancel")
    return public


@router.delete("/{job_id}", status_code=204, dependencies=[WriteAuth])
def delete_job(job_id: int, session: WriteSessionDep, settings: SettingsDep) -> Response:
    """Delete a job, its tasks, events and files (a running job is cancelled first)."""
    job = get_job_or_404(session, job_id)
    session.delete(job)
    session.commit()
    storage.remove_job_files(settings.data_dir, job_id)
    return Response(status_code=204)


# --- results ----------------------------------------------------------------------------

def _results(session: Session, settings, job_id: int) -> dict:
    job = get_job_or_404(session, job_id)
    if job.status != Status.succeeded.value:
        raise HTTPException(409, f"job is {job.status}; results exist once it has succeeded")
    try:
        return json.loads(storage.read_verified(settings.data_dir, job.results_path, job.results_sha256))
    except storage.IntegrityError as exc:
        raise HTTPException(410, f"results are unavailable: {exc}") from None


@router.get("/{job_id}/results", responses={409: {"description": "job has not succeeded"}})
def read_results(job_id: int, session: SessionDep, settings: SettingsDep) -> dict[str, Any]:
    """The aggregate results JSON (``summary``, ``metrics``, ``trials``; as the CLI writes it)."""
    return {"job_id": job_id, **_results(session, settings, job_id)}


@router.get("/{job_id}/results.csv", response_class=Response,
            responses={200: {"content": {"text/csv": {}}}, 409: {"description": "job has not succeeded"}})
def results_csv(job_id: int, session: SessionDep, settings: SettingsDep) -> Response:
    """One row per trial: its summary (J estimates, errors, refinements, convergence)."""
    trials = _results(session, settings, job_id)["trials"]
    buf = io.StringIO()
    rows = [_flatten(t) for t in trials]
    cols = list(dict.fromkeys(k for r in rows for k in r))
    w = csv.DictWriter(buf, fieldnames=cols)
    w.writeheader()
    w.writerows(rows)
    return _download(buf.getvalue().encode(), "text/csv", f"job_{job_id}_trials.csv")


@router.get("/{job_id}/results.npz", response_class=Response,
            responses={200: {"content": {"application/octet-stream": {}}}, 409: {"description": "job has not succeeded"}})
def results_npz(job_id: int, session: SessionDep, settings: SettingsDep) -> Response:
    """All trials' arrays in one ``.npz``, keys ``trial<index>/<field>`` (load with allow_pickle=False)."""
    _results(session, settings, job_id)
    merged = {}
    for index, rel, sha in _trial_files(session, job_id):
        for k, v in _load_trial(settings, rel, sha).items():
            merged[f"trial{index}/{k}"] = v
    return _download(storage.npz_bytes(merged), "application/octet-stream", f"job_{job_id}.npz")


@router.get("/{job_id}/results.nc", response_class=Response,
            responses={200: {"content": {"application/x-netcdf": {}}}, 409: {"description": "job has not succeeded"}})
def results_nc(job_id: int, session: SessionDep, settings: SettingsDep) -> Response:
    """The campaign as NetCDF-3 (``liaison.dataset``: dims trial, step, state, coefficient; CF units),
    the same file as ``liaison run --out FILE.nc``. Open with ``xarray.open_dataset``."""
    from liaison.dataset import campaign_dataset, netcdf_bytes
    from liaison.montecarlo import TrialResult

    results = _results(session, settings, job_id)
    trials = [TrialResult.from_arrays(_load_trial(settings, rel, sha)) for _, rel, sha in _trial_files(session, job_id)]
    data = netcdf_bytes(campaign_dataset(trials, results=results))
    return _download(data, "application/x-netcdf", f"job_{job_id}.nc")


# --- trials -----------------------------------------------------------------------------

def _trial_files(session: Session, job_id: int):
    return crud.trial_files(session.connection(), job_id=job_id)


def _load_trial(settings, rel, sha) -> dict[str, np.ndarray]:
    try:
        return storage.load_npz(storage.read_verified(settings.data_dir, rel, sha))
    except storage.IntegrityError as exc:
        raise HTTPException(410, f"trial data unavailable: {exc}") from None


def _task_or_404(session: Session, job_id: int, index: int) -> Task:
    get_job_or_404(session, job_id)
    task = session.exec(select(Task).where(Task.job_id == job_id, Task.kind == "trial",
                                           Task.trial_index == index)).first() if 0 <= index < ID_MAX else None
    if task is None:
        raise HTTPException(404, "Trial not found")
    return task


def _stored_trial(session: Session, settings, job_id: int, index: int) -> dict[str, np.ndarray]:
    task = _task_or_404(session, job_id, index)
    if task.status != Status.succeeded.value:
        raise HTTPException(409, f"trial {index} is {task.status}; its data exist once it has succeeded")
    return _load_trial(settings, task.npz_path, task.npz_sha256)


def trial_public(task: Task) -> TrialPublic:
    base = f"/api/jobs/{task.job_id}/trials/{task.trial_index}"
    return TrialPublic(index=task.trial_index, status=Status(task.status), attempts=task.attempts,
                       summary=json.loads(task.summary_json) if task.summary_json else None, error=task.error,
                       started_at=task.started_at, finished_at=task.finished_at, npz_sha256=task.npz_sha256,
                       links={"self": base, "csv": f"{base}.csv", "npz": f"{base}.npz"})


@router.get("/{job_id}/trials", response_model=list[TrialPublic])
def list_trials(job_id: int, session: SessionDep) -> list[TrialPublic]:
    get_job_or_404(session, job_id)
    tasks = session.exec(select(Task).where(Task.job_id == job_id, Task.kind == "trial").order_by(Task.trial_index)).all()
    return [trial_public(t) for t in tasks]


@router.get("/{job_id}/trials/{index}.csv", response_class=Response, responses={200: {"content": {"text/csv": {}}}})
def trial_csv(job_id: int, index: int, session: SessionDep, settings: SettingsDep) -> Response:
    """One row per filter step: t, Psi, J estimates and sigmas, NEES, NIS, the estimate, truth and P diagonal."""
    arrays = _stored_trial(session, settings, job_id, index)
    return _download(_trial_csv(arrays).encode(), "text/csv", f"job_{job_id}_trial_{index}.csv")


@router.get("/{job_id}/trials/{index}.npz", response_class=Response,
            responses={200: {"content": {"application/octet-stream": {}}}})
def trial_npz(job_id: int, index: int, session: SessionDep, settings: SettingsDep) -> Response:
    """The trial's stored ``.npz`` as written by the worker (``TrialResult.to_arrays()``)."""
    task = _task_or_404(session, job_id, index)
    if task.status != Status.succeeded.value:
        raise HTTPException(409, f"trial {index} is {task.status}; its data exist once it has succeeded")
    try:
        data = storage.read_verified(settings.data_dir, task.npz_path, task.npz_sha256)
    except storage.IntegrityError as exc:
        raise HTTPException(410, f"trial data unavailable: {exc}") from None
    return _download(data, "application/octet-stream", f"job_{job_id}_trial_{index}.npz",
                     {"X-Content-SHA256": task.npz_sha256})


@router.get("/{job_id}/trials/{index}")
def read_trial(job_id: int, index: int, session: SessionDep, settings: SettingsDep) -> dict[str, Any]:
    """A trial's status, summary and, once it has succeeded, its full time series."""
    task = _task_or_404(session, job_id, index)
    out = trial_public(task).model_dump(mode="json")
    out["series"] = None
    if task.status == Status.succeeded.value:
        out["series"] = {k: _jsonable(v) for k, v in _load_trial(settings, task.npz_path, task.npz_sha256).items()}
    return out


# --- helpers -----------------------------------------------------------------------------

def _jsonable(a: np.ndarray):
    if a.dtype.kind in "fc":
        v = a.tolist()
        return _finite(v)
    return a.tolist()


def _finite(v):
    if isinstance(v, list):
        return [_finite(x) for x in v]
    return v if isinstance(v, float) and math.isfinite(v) else (None if isinstance(v, float) else v)


EVENT_LISTS = ("refine_steps", "refine_times", "gated_steps")  # per-trial lists of any length


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if k in EVENT_LISTS and isinstance(v, list):  # variable length: one cell
            out[f"{prefix}{k}"] = ";".join(repr(x) for x in v)
        elif isinstance(v, list) and all(not isinstance(x, (list, dict)) for x in v) and len(v) <= 64:
            for i, x in enumerate(v):
                out[f"{prefix}{k}_{i}"] = x
            if not v:
                out[f"{prefix}{k}"] = ""
        elif isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


STATE_NAMES = [f"{sc}_{q}" for sc in ("sc1", "sc2") for q in
               ("x_km", "y_km", "z_km", "vx_km_s", "vy_km_s", "vz_km_s")]


def _trial_csv(a: dict[str, np.ndarray]) -> str:
    names = [str(n) for n in a["J_names"]]
    K1 = len(a["t"])
    nis = np.concatenate([[np.nan], a["nis"]])  # NIS exists for steps 1..K
    header = ["step", "t_s", "psi_percent"] + [f"{n}_est" for n in names] + [f"{n}_sigma" for n in names] \
        + ["nees", "nis"] + [f"est_{s}" for s in STATE_NAMES] + [f"true_{s}" for s in STATE_NAMES] \
        + [f"P_{s}" for s in STATE_NAMES]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    for k in range(K1):
        row = [k, a["t"][k], a["psi"][k], *a["J_est"][k], *a["sigma_J"][k], a["nees"][k], nis[k],
               *a["x_est"][k], *a["x_true"][k], *a["P_diag"][k]]
        w.writerow(["" if isinstance(x, float) and not math.isfinite(x) else repr(float(x)) if isinstance(x, (float, np.floating)) else x
                    for x in row])
    return buf.getvalue()


def _download(data: bytes, media_type: str, filename: str, headers: dict | None = None) -> Response:
    return Response(content=data, media_type=media_type,
                    headers={"Content-Disposition": f'attachment; filename="{filename}"', **(headers or {})})
