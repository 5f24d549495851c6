"""Stored scenarios: validated, canonicalised, content-addressed (sha256)."""

from __future__ import annotations

import json
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError
from sqlmodel import func, select

from app import crud
from app.api.deps import SessionDep, WriteAuth, WriteSessionDep
from app.models import ScenarioPublic, ScenarioRecord, ScenariosPublic
from liaison.scenario import Scenario

router = APIRouter(prefix="/api/scenarios", tags=["scenarios"])


def to_public(rec: ScenarioRecord) -> ScenarioPublic:
    content = json.loads(rec.content)
    return ScenarioPublic(id=rec.id, name=rec.name, sha256=rec.sha256, created_at=rec.created_at,
                          hypothesis_count=Scenario.model_validate(content).hypothesis_count, scenario=content)


def validate_scenario(payload: Any, loc: tuple = ("body", "scenario")) -> Scenario:
    """Validate with the engine's model; errors become a 422 naming ``scenario.<field>``."""
    try:
        return Scenario.model_validate(payload)
    except ValidationError as exc:
        errors = exc.errors(include_url=False, include_context=False, include_input=False)
        raise RequestValidationError([{**e, "loc": (*loc, *e["loc"])} for e in errors]) from None


def upsert_scenario(session, scenario: Scenario) -> tuple[ScenarioRecord, bool]:
    """The stored record with this content (sha256), creating it if new."""
    canonical = crud.canonical_json(scenario)
    sha = crud.content_sha256(canonical)
    rec = session.exec(select(ScenarioRecord).where(ScenarioRecord.sha256 == sha)).first()
    if rec is not None:
        return rec, False
    rec = ScenarioRecord(name=scenario.name, sha256=sha, content=canonical)
    session.add(rec)
    session.flush()
    return rec, True


SCENARIO_BODY = {"requestBody": {"required": True, "content": {"application/json": {
    "schema": {"$ref": "#/components/schemas/Scenario"}}},
    "description": "a scenario (see GET /api/presets/{name} for complete examples); "
                   "`{\"scenario\": {...}}` is accepted too"}}


@router.post("", status_code=201, response_model=ScenarioPublic, dependencies=[WriteAuth],
             openapi_extra=SCENARIO_BODY, responses={200: {"model": ScenarioPublic, "description": "already stored"}})
async def create_scenario(request: Request, response: Response, session: WriteSessionDep) -> ScenarioPublic:
    """Validate and store a scenario. Storing the same content again returns the stored one (200)."""
    try:
        payload = json.loads(await request.body())
    except (ValueError, UnicodeDecodeError) as exc:
        raise RequestValidationError([{"type": "json_invalid", "loc": ("body",), "msg": f"JSON decode error: {exc}",
                                       "input": None}]) from None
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
    rec = session.get(ScenarioRecord, scenario_id) if 0 < scenario_id < 2**62 else None
    if rec is None:
        raise HTTPException(404, "Scenario not found")
    return to_public(rec)


@router.delete("/{scenario_id}", status_code=204, dependencies=[WriteAuth])
def delete_scenario(scenario_id: int, session: WriteSessionDep) -> Response:
    """Delete a stored scenario. Jobs keep their own copy (their ``scenario_id`` becomes null)."""
    rec = session.get(ScenarioRecord, scenario_id) if 0 < scenario_id < 2**62 else None
    if rec is None:
        raise HTTPException(404, "Scenario not found")
    session.delete(rec)
    session.commit()
    return Response(status_code=204)
