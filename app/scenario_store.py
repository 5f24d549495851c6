"""Stored scenarios: canonical JSON, content-addressed by sha256."""

from __future__ import annotations

from sqlmodel import Session, select

from app.lifecycle import canonical_json, content_sha256
from app.models import ScenarioRecord
from liaison.scenario import Scenario


def upsert_scenario(session: Session, scenario: Scenario) -> tuple[ScenarioRecord, bool]:
    """The stored record with this content (sha256), creating it if new."""
    canonical = canonical_json(scenario)
    sha = content_sha256(canonical)
    rec = session.exec(select(ScenarioRecord).where(ScenarioRecord.sha256 == sha)).first()
    if rec is not None:
        return rec, False
    rec = ScenarioRecord(name=scenario.name, sha256=sha, content=canonical)
    session.add(rec)
    session.flush()
    return rec, True
