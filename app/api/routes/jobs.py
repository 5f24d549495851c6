"""Monte Carlo jobs: create, list, read, cancel, delete, and their results.

Thin handlers: the lifecycle (:mod:`app.lifecycle`) writes, the read models
(:mod:`app.views`) read, the exports (:mod:`app.exports`) format.
"""

from __future__ import annotations

import json
import threading
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Response
from fastapi.responses import StreamingResponse

from app import exports, lifecycle, storage, studies, views
from app.api.deps import SessionDep, SettingsDep, WriteAuth, WriteSessionDep
from app.api.errors import located_error, validate_scenario
from app.lifecycle import Status
from app.scenario_store import upsert_scenario
from app.models import Job, JobCreate, JobPublic, JobsPublic, ScenarioRecord, TrialPublic
from app.views import ID_MAX, get_or_404
from liaison.budgets import BudgetError, check_resources
from liaison.catalog import get_preset
from liaison.scenario import Scenario

router = APIRouter(prefix="/api/jobs", tags=["jobs"])
NOT_SUCCEEDED = {409: {"description": "job has not succeeded"}}
# SQLite takes one writer at a time anyway; letting only a few submissions do their Python work
# at once keeps a burst of them (50 at once in the load test) from holding the GIL against
# every other request.
_SUBMISSIONS = threading.BoundedSemaphore(2)


def _stream(export: exports.Export) -> StreamingResponse:
    return StreamingResponse(iter(export.chunks), media_type=export.media_type,
                             headers={"Content-Disposition": f'attachment; filename="{export.filename}"',
                                      **(export.headers or {})})


# --- create / list / read ------------------------------------------------------------

def _base_scenario(body: JobCreate, session) -> tuple[Scenario, int | None]:
    if body.preset is not None:
        return get_preset(body.preset), None
    if body.scenario is not None:
        return body.scenario, None
    rec = get_or_404(session, ScenarioRecord, body.scenario_id, "Scenario")
    return validate_scenario(json.loads(rec.content)), rec.id


def _check_budget(scenario: Scenario, settings) -> None:
    try:
        check_resources(scenario, work=settings.budget_work, memory_bytes=settings.budget_memory_bytes,
                        stored_bytes=settings.budget_stored_bytes)
    except BudgetError as exc:
        loc = exc.loc if exc.loc == ("trials",) else ("scenario", *exc.loc)
        raise located_error(loc, f"{exc.msg} (LIAISON_BUDGET_*)", exc.type) from None


@router.post("", status_code=201, response_model=JobPublic, dependencies=[WriteAuth],
             responses={404: {"description": "scenario_id not found"}})
def create_job(body: JobCreate, session: WriteSessionDep, settings: SettingsDep) -> JobPublic:
    """Queue a job from a preset, an inline scenario or a stored scenario.

    ``{"preset": "vesta-j2", "trials": 2, "seed": 7}`` is the smallest useful body.
    A job over the budget (memory per trial, work, stored bytes) gets 422 naming the field.
    """
    with _SUBMISSIONS:
        return _create_job(body, session, settings)


def _create_job(body: JobCreate, session, settings) -> JobPublic:
    import liaison

    base, scenario_id = _base_scenario(body, session)
    trials = base.trials if body.trials is None else body.trials
    if trials > settings.max_trials:
        raise located_error(("trials",), f"at most {settings.max_trials} trials per job (LIAISON_MAX_TRIALS)",
                            "less_than_equal")
    seed = base.seed if body.seed is None else body.seed
    scenario = validate_scenario({**base.model_dump(mode="json"), "trials": trials, "seed": seed})
    _check_budget(scenario, settings)
    if body.scenario is not None:
        scenario_id = upsert_scenario(session, body.scenario)[0].id
    job_id = lifecycle.insert_job(session.connection(), scenario=scenario, preset=body.preset,
                                  scenario_id=scenario_id, engine_version=liaison.__version__)
    public = views.job_public(session.get(Job, job_id))
    session.commit()  # last: no write transaction may outlive the handler (its teardown waits for a thread)
    return public


@router.get("", response_model=JobsPublic)
def list_jobs(session: SessionDep, status: Annotated[Status | None, Query(description="only jobs in this status")] = None,
              limit: Annotated[int, Query(ge=1, le=500)] = 50,
              offset: Annotated[int, Query(ge=0, le=ID_MAX)] = 0) -> JobsPublic:
    """Jobs, newest first, optionally filtered by status; paged with ``limit``/``offset``."""
    return views.list_jobs(session, status, limit, offset)


@router.get("/{job_id}", response_model=JobPublic)
def read_job(job_id: int, session: SessionDep) -> JobPublic:
    return views.read_job(session, job_id)


@router.get("/{job_id}/scenario", response_model=dict[str, Any])
def read_job_scenario(job_id: int, session: SessionDep) -> dict[str, Any]:
    """The exact scenario the job runs (with its trials and seed), as ``GET /api/presets/{name}`` gives one."""
    return views.job_scenario(session, job_id)


@router.post("/{job_id}/cancel", response_model=JobPublic, dependencies=[WriteAuth],
             responses={404: {"description": "Job not found"}, 409: {"description": "job already finished"}})
def cancel_job(job_id: int, session: WriteSessionDep) -> JobPublic:
    """Cancel a queued or running job. A running trial stops within a few seconds."""
    before = lifecycle.cancel_job(session.connection(), job_id=job_id) if 0 < job_id < ID_MAX else None
    public = views.read_job(session, job_id) if before is not None else None
    session.commit()
    if public is None:
        raise HTTPException(404, "Job not found")
    if before in (Status.succeeded, Status.failed):
        raise HTTPException(409, f"job already {before.value}; nothing to cancel")
    return public


@router.delete("/{job_id}", status_code=204, dependencies=[WriteAuth],
               responses={409: {"description": "the job is a study's cell"}})
def delete_job(job_id: int, session: WriteSessionDep, settings: SettingsDep) -> Response:
    """Delete a job, its tasks, events and files (a running job is cancelled first). Its id is never reused.
    A study's cell is deleted with its study (``DELETE /api/studies/{id}``), never alone: 409."""
    job = get_or_404(session, Job, job_id, "Job")
    cell = studies.cell_job_of(session.connection(), job_id)
    if cell is not None:
        session.rollback()
        raise HTTPException(409, f"job {job_id} is cell {cell[1]} of study {cell[0]}; cancel or delete the study "
                                 f"(/api/studies/{cell[0]}) instead")
    session.delete(job)
    session.commit()
    storage.remove_job_files(settings.data_dir, job_id)
    return Response(status_code=204)


# --- results ----------------------------------------------------------------------------

@router.get("/{job_id}/results", responses=NOT_SUCCEEDED)
def read_results(job_id: int, session: SessionDep, settings: SettingsDep) -> dict[str, Any]:
    """The aggregate results JSON (``summary``, ``metrics``, ``trials``; as the CLI writes it)."""
    return {"job_id": job_id, **views.results(session, settings.data_dir, job_id)}


@router.get("/{job_id}/results.csv", response_class=StreamingResponse,
            responses={200: {"content": {"text/csv": {}}}, **NOT_SUCCEEDED})
def results_csv(job_id: int, session: SessionDep, settings: SettingsDep) -> StreamingResponse:
    """One row per trial: its summary (J estimates, errors, refinements, convergence)."""
    return _stream(exports.results_csv(job_id, views.results(session, settings.data_dir, job_id)["trials"]))


@router.get("/{job_id}/results.npz", response_class=StreamingResponse,
            responses={200: {"content": {"application/octet-stream": {}}}, **NOT_SUCCEEDED})
def results_npz(job_id: int, session: SessionDep, settings: SettingsDep) -> StreamingResponse:
    """All trials' arrays in one ``.npz``, keys ``trial<index>/<field>`` (load with allow_pickle=False).
    Every trial file is checked first: a missing or damaged one is a 410, never a body cut short."""
    loaders = views.trial_loaders(session, settings.data_dir, job_id, verify_first=True)
    return _stream(exports.results_npz(job_id, loaders))


@router.get("/{job_id}/results.nc", response_class=Response,
            responses={200: {"content": {"application/x-netcdf": {}}}, **NOT_SUCCEEDED})
def results_nc(job_id: int, session: SessionDep, settings: SettingsDep) -> Response:
    """The campaign as NetCDF-3 (``liaison.dataset``: dims trial, step, state, coefficient; CF units),
    the same file as ``liaison run --out FILE.nc``. Open with ``xarray.open_dataset``."""
    from liaison.dataset import campaign_dataset, netcdf_bytes
    from liaison.montecarlo import TrialResult

    results = views.results(session, settings.data_dir, job_id)
    trials = [TrialResult.from_arrays(load()) for _, load in views.trial_loaders(session, settings.data_dir, job_id)]
    return Response(netcdf_bytes(campaign_dataset(trials, results=results)), media_type="application/x-netcdf",
                    headers={"Content-Disposition": f'attachment; filename="job_{job_id}.nc"'})


# --- trials -----------------------------------------------------------------------------

@router.get("/{job_id}/trials", response_model=list[TrialPublic])
def list_trials(job_id: int, session: SessionDep) -> list[TrialPublic]:
    return views.list_trials(session, job_id)


@router.get("/{job_id}/trials/{index}.csv", response_class=StreamingResponse,
            responses={200: {"content": {"text/csv": {}}}})
def trial_csv(job_id: int, index: int, session: SessionDep, settings: SettingsDep) -> StreamingResponse:
    """One row per filter step: t, Psi, J estimates and sigmas, NEES, NIS, the estimate, truth and P diagonal."""
    task = views.succeeded_trial(session, job_id, index)
    arrays = views.trial_arrays(settings.data_dir, task.npz_path, task.npz_sha256)
    return _stream(exports.trial_csv(job_id, index, arrays))


@router.get("/{job_id}/trials/{index}.npz", response_class=StreamingResponse,
            responses={200: {"content": {"application/octet-stream": {}}}})
def trial_npz(job_id: int, index: int, session: SessionDep, settings: SettingsDep) -> StreamingResponse:
    """The trial's stored ``.npz`` as written by the worker (``TrialResult.to_arrays()``)."""
    task = views.succeeded_trial(session, job_id, index)
    data = views.verified_bytes(settings.data_dir, task.npz_path, task.npz_sha256, "trial data")
    return _stream(exports.trial_npz(job_id, index, data, task.npz_sha256))


@router.get("/{job_id}/trials/{index}")
def read_trial(job_id: int, index: int, session: SessionDep, settings: SettingsDep) -> dict[str, Any]:
    """A trial's status, summary and, once it has succeeded, its full time series."""
    return views.trial_with_series(session, settings.data_dir, job_id, index)


# --- figures ----------------------------------------------------------------------------
# GET /{job_id}/figures[/{name}]: the paper's figures drawn by liaison.figures (app/api/routes/figures.py)

from app.api.routes import figures as _figures  # noqa: E402

router.include_router(_figures.router)
