"""Study tables (issue 11): a study groups ordinary jobs, one per cell.

``study`` holds the study file as given (``spec_json``) and its axes as expanded at
submission (``axes_json``: path, values, units), so a study's cells never change after
it is queued, even if a preset does. ``study_cell`` links each cell (flat ``cell_index``,
C order over the axes) to its campaign job. The cells' trials are the jobs' ordinary
tasks: claims, leases, kill -9 recovery and Dask come from the job queue.
"""

from __future__ import annotations

from datetime import datetime, timezone

from sqlalchemy import Column, ForeignKey, Integer, Text, UniqueConstraint
from sqlmodel import Field, SQLModel


def _utcnow() -> datetime:
    return datetime.now(timezone.utc)


class Study(SQLModel, table=True):
    __tablename__ = "study"
    __table_args__ = {"sqlite_autoincrement": True}
    id: int | None = Field(default=None, primary_key=True)
    name: str = Field(max_length=64)
    mode: str = Field(max_length=16)
    trials: int
    seed: int
    spec_json: str = Field(sa_column=Column(Text, nullable=False))
    axes_json: str = Field(sa_column=Column(Text, nullable=False))
    cells_total: int
    cancel_requested: bool = False
    created_at: datetime = Field(default_factory=_utcnow)


class StudyCell(SQLModel, table=True):
    __tablename__ = "study_cell"
    __table_args__ = (UniqueConstraint("study_id", "cell_index", name="uq_study_cell_index"),
                      {"sqlite_autoincrement": True})
    id: int | None = Field(default=None, primary_key=True)
    study_id: int = Field(sa_column=Column(Integer, ForeignKey("study.id", ondelete="CASCADE"), nullable=False,
                                           index=True))
    cell_index: int
    job_id: int | None = Field(default=None, sa_column=Column(Integer, ForeignKey("job.id", ondelete="SET NULL"),
                                                               nullable=True, index=True))
    values_json: str = Field(sa_column=Column(Text, nullable=False))
