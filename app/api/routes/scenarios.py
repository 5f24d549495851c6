"""Stored scenarios: validated, canonicalised, content-addressed (sha256)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from sqlmodel import func, select

from app.api.deps import SessionDep, WriteAuth, WriteSessionDep
from app.api.errors import parse_json_body, validate_scenario
from app.models import ScenarioPublic, ScenarioRecord, ScenariosPublic
from app.scenario_store import upsert_scenario
from app.views import get_or_404, scenario_public as to_public
from liaison.scenario import Scenario

router = APIRouter(prefix="/api/scenarios", tags=["scenarios"])


SCENARIO_BODY = {"requestBody": {"required": True, "content": {"application/json": {
    "schema": {"$ref": "#/components/schemas/Scenario"}}},
    "description": "a scenario (see GET /api/presets/{name} for complete examples); "
                   "`{\"scenario\": {...}}` is accepted too"}}


@router.post("", status_code=201, response_model=ScenarioPublic, dependencies=[WriteAuth],
             openapi_extra=SCENARIO_BODY, responses={200: {"model": ScenarioPublic, "description": "already stored"}})
async def create_scenario(request: Request, response: Response, session: WriteSessionDep) -> ScenarioPublic:
    """Validate and store a scenario. Storing the same content again returns the stored one (200)."""
    payload = parse_json_body(await request.body())
    if isinstance(payload, dict) and set(payload) == {"scenario"}:
        payload = payload["scenario"]
    scenario = validate_scenario(payload)
    public, created = await run_in_threadpool(_store, session, scenario)  # SQLite off the event loop
    response.status_code = status.HTTP_201_CREATED if created else status.HTTP_200_OK
    return public


def _store(session, scenario: Scenario) -> tuple[ScenarioPublic, bool]:
    rec, created = upsert_scenario(session, scenario)
    public = to_public(rec)
    session.commit()
    return public, created


@router.get("", response_model=ScenariosPublic)
def list_scenarios(session: SessionDep, limit: Annotated[int, Query(ge=1, le=500)] = 50,
                   offset: Annotated[int, Query(ge=0, le=2**62)] = 0) -> ScenariosPublic:
    total = session.exec(select(func.count()).select_from(ScenarioRecord)).one()
    recs = session.exec(select(ScenarioRecord).order_by(ScenarioRecord.id.desc()).offset(offset).limit(limit)).all()
    return ScenariosPublic(items=[to_public(r) for r in recs], total=total, limit=limit, offset=offset)


@router.get("/{scenario_id}", response_model=ScenarioPublic)
def read_scenario(scenario_id: int, session: SessionDep) -> ScenarioPublic:
    return to_public(get_or_404(session, ScenarioRecord, scenario_id, "Scenario"))


@router.delete("/{scenario_id}", status_code=204, dependencies=[WriteAuth])
def delete_scenario(scenario_id: int, session: WriteSessionDep) -> Response:
    """Delete a stored scenario. Jobs keep their own copy (their ``scenario_id`` becomes null)."""
    session.delete(get_or_404(session, ScenarioRecord, scenario_id, "Scenario"))
    session.commit()
    return Response(status_code=204)
