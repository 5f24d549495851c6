"""SQLModel tables and their API shapes (FastAPI-template families).

Tables: ``scenario`` (stored scenario with content sha256), ``job`` (one Monte Carlo
study), ``task`` (one claimable unit of a job: a trial, or the final aggregation),
``event`` (the SSE log; its autoincrement id is the SSE ``id``).

Statuses are stored as the words of :class:`app.lifecycle.Status`; the lifecycle binds
them as SQL parameters and the public models type them with the enum. Ids are
AUTOINCREMENT: never reused, so an old id can never name a newer job.
"""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field as PField, model_validator
from sqlalchemy import Column, ForeignKey, Index, Integer, Text, UniqueConstraint
from sqlmodel import Field, SQLModel

from app.lifecycle import Kind, Status
from liaison.catalog import PRESET_NAMES
from liaison.scenario import Scenario, WholeNumber


PresetName = Literal[PRESET_NAMES]  # type: ignore[valid-type]


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


# --- scenarios -------------------------------------------------------------------

class ScenarioBase(SQLModel):
    name: str = Field(max_length=64)
    sha256: str = Field(max_length=64, index=True, unique=True)


class ScenarioRecord(ScenarioBase, table=True):
    __tablename__ = "scenario"
    __table_args__ = {"sqlite_autoincrement": True}
    id: int | None = Field(default=None, primary_key=True)
    content: str = Field(sa_column=Column(Text, nullable=False))  # canonical JSON
    created_at: datetime = Field(default_factory=utcnow)


class ScenarioPublic(ScenarioBase):
    id: int
    created_at: datetime
    hypothesis_count: int
    scenario: dict[str, Any]


class ScenariosPublic(BaseModel):
    items: list[ScenarioPublic]
    total: int
    limit: int
    offset: int


# --- jobs ------------------------------------------------------------------------

class JobBase(SQLModel):
    name: str = Field(max_length=64)
    preset: str | None = Field(default=None, max_length=64)
    trials: int
    seed: int
    engine_version: str = Field(max_length=32)
    scenario_sha256: str = Field(max_length=64)


class Job(JobBase, table=True):
    __tablename__ = "job"
    __table_args__ = {"sqlite_autoincrement": True}
    id: int | None = Field(default=None, primary_key=True)
    status: str = Field(default=Status.queued.value, max_length=16, index=True)
    scenario_id: int | None = Field(
        default=None, sa_column=Column(Integer, ForeignKey("scenario.id", ondelete="SET NULL"), nullable=True))
    scenario_json: str = Field(sa_column=Column(Text, nullable=False))
    trials_done: int = 0
    cancel_requested: bool = False
    error: str | None = Field(default=None, sa_column=Column(Text, nullable=True))
    summary_json: str | None = Field(default=None, sa_column=Column(Text, nullable=True))
    results_path: str | None = Field(default=None, max_length=255)
    results_sha256: str | None = Field(default=None, max_length=64)
    created_at: datetime = Field(default_factory=utcnow)
    started_at: datetime | None = None
    finished_at: datetime | None = None


class JobCreate(BaseModel):
    """Exactly one of ``preset``, ``scenario``, ``scenario_id``; ``trials`` and ``seed``
    default to the scenario's own."""

    model_config = ConfigDict(extra="forbid")

    preset: PresetName | None = PField(None, description="a preset name, see GET /api/presets")
    scenario: Scenario | None = PField(None, description="a full scenario (validated)")
    scenario_id: WholeNumber | None = PField(None, ge=1, le=2**62, description="a stored scenario, see POST /api/scenarios")
    trials: WholeNumber | None = PField(None, ge=1, le=100_000, description="Monte Carlo trials; default: the scenario's")
    seed: WholeNumber | None = PField(None, ge=0, le=2**63 - 1, description="master seed; default: the scenario's")

    @model_validator(mode="after")
    def _one_source(self) -> "JobCreate":
        given = [k for k in ("preset", "scenario", "scenario_id") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of 'preset', 'scenario' or 'scenario_id'"
                             + (f" (got {', '.join(given)})" if given else ""))
        return self


class Progress(BaseModel):
    trials_done: int
    trials_total: int
    fraction: float


class JobPublic(JobBase):
    id: int
    status: Status
    scenario_id: int | None
    progress: Progress
    cancel_requested: bool
    error: str | None
    storage_error: str | None = PField(None, description="set while the job waits to retry a result write that failed")
    summary: dict[str, Any] | None = None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    dashboard_url: str
    links: dict[str, str]


class JobsPublic(BaseModel):
    items: list[JobPublic]
    total: int
    limit: int
    offset: int


# --- tasks (claimable units) -------------------------------------------------------

class Task(SQLModel, table=True):
    """A trial (``kind='trial'``, ``trial_index`` 0..trials-1) or the job's final
    aggregation (``kind='aggregate'``, ``trial_index`` -1). Claimed with a lease."""

    __tablename__ = "task"
    __table_args__ = (
        UniqueConstraint("job_id", "kind", "trial_index", name="uq_task_job_kind_index"),
        Index("ix_task_claim", "status", "lease_expires_at"),
        {"sqlite_autoincrement": True},
    )
    id: int | None = Field(default=None, primary_key=True)
    job_id: int = Field(sa_column=Column(Integer, ForeignKey("job.id", ondelete="CASCADE"), nullable=False, index=True))
    kind: str = Field(default=Kind.trial.value, max_length=16)
    trial_index: int
    status: str = Field(default=Status.queued.value, max_length=16)
    worker_id: str | None = Field(default=None, max_length=128)
    lease_expires_at: float | None = None  # unix time, s
    heartbeat_at: float | None = None  # unix time, s
    attempts: int = 0
    storage_failures: int = 0  # result writes that failed in a row; the task waits before retrying
    not_before: float | None = None  # unix time, s: not claimable before (storage backoff)
    engine_version: str | None = Field(default=None, max_length=32)
    npz_path: str | None = Field(default=None, max_length=255)
    npz_sha256: str | None = Field(default=None, max_length=64)
    summary_json: str | None = Field(default=None, sa_column=Column(Text, nullable=True))
    error: str | None = Field(default=None, sa_column=Column(Text, nullable=True))
    started_at: datetime | None = None
    finished_at: datetime | None = None


class TrialPublic(BaseModel):
    index: int
    status: Status
    attempts: int
    summary: dict[str, Any] | None
    error: str | None
    started_at: datetime | None
    finished_at: datetime | None
    npz_sha256: str | None
    links: dict[str, str]


# --- events (SSE log) ----------------------------------------------------------------

class Event(SQLModel, table=True):
    __tablename__ = "event"
    # AUTOINCREMENT: ids are never reused after step events are pruned (SSE resume).
    __table_args__ = (Index("ix_event_job_id_id", "job_id", "id"), {"sqlite_autoincrement": True})
    id: int | None = Field(default=None, sa_column=Column(Integer, primary_key=True, autoincrement=True))
    job_id: int = Field(sa_column=Column(Integer, ForeignKey("job.id", ondelete="CASCADE"), nullable=False))
    type: str = Field(max_length=16)
    trial_index: int | None = None
    data: str = Field(sa_column=Column(Text, nullable=False))
    created_at: float  # unix time, s

from app import study_models  # noqa: E402,F401  (registers the study tables on SQLModel.metadata)
