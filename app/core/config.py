"""Deployment settings, in one place (env prefix ``LIAISON_``).

Scientific parameters never come from the environment: they live in the validated
scenario. Everything here is a deployment knob.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from liaison.budgets import DEFAULT_BUDGET_MEMORY_BYTES, DEFAULT_BUDGET_STORED_BYTES, DEFAULT_BUDGET_WORK

DB_FILENAME = "liaison.sqlite"


class Settings(BaseSettings):
    """Service settings. Every field can be set as ``LIAISON_<NAME>``."""

    model_config = SettingsConfigDict(env_prefix="LIAISON_", extra="ignore")

    data_dir: Path = Field(Path("./data"), description="SQLite file and result arrays live here")
    api_token: SecretStr | None = Field(None, description="if set, write endpoints need 'Authorization: Bearer <token>'")
    dask_scheduler: str | None = Field(None, description="e.g. tcp://host:8786; unset = local execution")
    dask_slots: int | None = Field(None, ge=1, le=1024, description="concurrent trials sent to Dask; default = cluster threads")
    max_body_bytes: int = Field(1_000_000, ge=1024, description="larger request bodies get 413")
    budget_work: int = Field(DEFAULT_BUDGET_WORK, ge=1,
                             description="trials x hypotheses x steps x propagator substeps per job")
    budget_memory_bytes: int = Field(DEFAULT_BUDGET_MEMORY_BYTES, ge=2**20,
                                     description="estimated peak memory of one trial, bytes (default 4 GiB)")
    budget_stored_bytes: int = Field(DEFAULT_BUDGET_STORED_BYTES, ge=2**20,
                                     description="estimated bytes one job stores, bytes (default 2 GiB)")
    max_trials: int = Field(10_000, ge=1, description="trials per job")
    cors_origins: Annotated[list[str], NoDecode] = Field(default_factory=list, description="comma-separated; empty = CORS closed")
    allowed_hosts: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="comma-separated host names (no port) that writes may name in their Host "
        "header, besides the address the connection came in on and localhost/127.0.0.1/::1; with no token set, a "
        "write naming another Host is refused (DNS rebinding)")
    lease_s: float = Field(30.0, gt=0, description="task lease, seconds; a dead worker's task is re-claimed after it")
    heartbeat_s: float | None = Field(None, gt=0, description="lease renewal period, seconds; default lease_s / 3")
    poll_s: float = Field(0.5, gt=0, description="idle worker poll period, seconds")
    flush_s: float = Field(0.25, gt=0, description="period of step-event flushes and cancel checks, seconds")
    max_attempts: int = Field(3, ge=1, description="claims of one task before its job fails as lost")
    sse_poll_s: float = Field(0.25, gt=0, description="SSE database poll period, seconds")
    sse_keepalive_s: float = Field(15.0, gt=0, le=3600, description="an idle SSE stream gets a ': ping' comment "
                                   "this often, seconds (so proxies and clients with read timeouts keep it)")

    @field_validator("api_token", "dask_scheduler", mode="before")
    @classmethod
    def _empty_is_unset(cls, v):
        # compose passes ${LIAISON_API_TOKEN:-} as "": that means "no token", never "the empty token"
        return None if isinstance(v, str) and not v.strip() else v

    @field_validator("cors_origins", "allowed_hosts", mode="before")
    @classmethod
    def _split(cls, v):
        if isinstance(v, str):
            return [s.strip() for s in v.split(",") if s.strip()]
        return v

    @property
    def db_path(self) -> Path:
        return self.data_dir / DB_FILENAME

    @property
    def database_url(self) -> str:
        return f"sqlite:///{self.db_path}"

    @property
    def heartbeat_period_s(self) -> float:
        return self.heartbeat_s if self.heartbeat_s is not None else self.lease_s / 3.0


def get_settings(data_dir: str | os.PathLike | None = None, **overrides) -> Settings:
    """Settings from the environment, with ``data_dir`` and keyword overrides on top."""
    if data_dir is not None:
        overrides["data_dir"] = Path(data_dir)
    settings = Settings(**overrides)
    settings.data_dir = settings.data_dir.resolve()
    return settings
