"""The paper's figures of a finished job, drawn by :mod:`liaison.figures` from the job's Dataset.

The dashboard's job page shows these (``Plotly.newPlot(el, fig.data, fig.layout)``), the
reproduction report exports the same module's figures as images: one visual language.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query, Response

from app import views
from app.api.deps import SessionDep, SettingsDep
from app.models import Job
from liaison import figures

router = APIRouter(tags=["figures"])  # under /api/jobs: app/api/routes/jobs.py includes it
OverQuery = Annotated[Literal["converged", "all", "crlb5"], Query(
    description="the trials the statistics are over: converged (the headline, as the paper), all, or crlb5")]
RESPONSES = {404: {"description": "job or figure not found"},
             409: {"description": "job has not succeeded, or no trial is in the chosen set"},
             410: {"description": "a stored file is missing or damaged"}}

# A succeeded job's files never change and its id is never reused, so its Dataset can be
# kept: the job page asks for a dozen figures at once. A few jobs' worth, oldest dropped.
_CACHE: OrderedDict[tuple[str, int, str], Any] = OrderedDict()
_CACHE_SIZE = 4
_LOCK = threading.Lock()


NAMES = [*figures.DASHBOARD_FIGURES, "orbits"]  # what liaison.figures draws from a Dataset


def _dataset(session, settings, job_id: int, results: dict):
    from liaison.dataset import campaign_dataset
    from liaison.montecarlo import TrialResult

    key = (str(settings.data_dir), job_id, session.get(Job, job_id).results_sha256 or "")
    with _LOCK:
        if key in _CACHE:
            _CACHE.move_to_end(key)
            return _CACHE[key]
        trials = [TrialResult.from_arrays(load()) for _, load in views.trial_loaders(session, settings.data_dir, job_id)]
        ds = campaign_dataset(trials, results=results)
        _CACHE[key] = ds
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
        return ds


@router.get("/{job_id}/figures", responses=RESPONSES)
def list_figures(job_id: int, session: SessionDep, settings: SettingsDep,
                 over: OverQuery = "converged") -> dict[str, Any]:
    """The names of the job's figures (in the job page's order), each with its URL."""
    views.results(session, settings.data_dir, job_id)  # 404 / 409 / 410
    return {"job_id": job_id, "over": over,
            "figures": [{"name": n, "url": f"/api/jobs/{job_id}/figures/{n}?over={over}"} for n in NAMES]}


@router.get("/{job_id}/figures/{name}", response_class=Response,
            responses={200: {"content": {"application/json": {}},
                             "description": "a Plotly figure: {data, layout}"}, **RESPONSES})
def read_figure(job_id: int, name: str, session: SessionDep, settings: SettingsDep,
                over: OverQuery = "converged") -> Response:
    """One figure as Plotly JSON (``{data, layout}``, plain arrays, NaN as null), drawn by
    ``liaison.figures`` from the job's Dataset; statistics over the ``over`` set of trials."""
    results = views.results(session, settings.data_dir, job_id)  # 404 / 409 / 410 first
    if name not in NAMES:
        raise HTTPException(404, f"no figure named {name!r}; the figures are: {', '.join(NAMES)}")
    ds = _dataset(session, settings, job_id, results)
    try:
        fig = figures.figure(ds, name, over)
    except ValueError as exc:  # an empty set of trials
        raise HTTPException(409, f"{exc}; choose another set (over=all)") from None
    return Response(figures.figure_json(fig), media_type="application/json")
