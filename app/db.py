"""SQLite engine: WAL, busy_timeout, foreign keys, explicit BEGIN / BEGIN IMMEDIATE.

pysqlite's own transaction handling is switched off (``isolation_level = None``) and
SQLAlchemy's ``begin`` event emits the BEGIN, per the SQLAlchemy SQLite docs. Writers
use :func:`write_engine`, whose transactions start with ``BEGIN IMMEDIATE`` so the
write lock is taken up front and two writers never deadlock on a lock upgrade.
"""

from __future__ import annotations

from collections.abc import Iterator

from sqlalchemy import Engine, create_engine, event
from starlette.requests import Request
from sqlmodel import Session

from app.core.config import Settings

BUSY_TIMEOUT_MS = 30_000  # how long a writer waits for the lock, ms


def make_engine(settings: Settings) -> Engine:
    """A new engine for ``<data_dir>/liaison.sqlite`` (creates the directory)."""
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    engine = create_engine(
        settings.database_url,
        connect_args={"check_same_thread": False, "timeout": BUSY_TIMEOUT_MS / 1000},
        pool_size=20, max_overflow=40, pool_timeout=60,
    )

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn, _record):
        dbapi_conn.isolation_level = None
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn):
        immediate = conn.get_execution_options().get("sqlite_immediate", False)
        conn.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")

    return engine


def write_engine(engine: Engine) -> Engine:
    """The same engine (same pool) with ``BEGIN IMMEDIATE`` transactions."""
    return engine.execution_options(sqlite_immediate=True)


def get_session(request: Request) -> Iterator[Session]:
    """FastAPI dependency: a read session (deferred BEGIN) on the app's engine."""
    with Session(request.app.state.engine, expire_on_commit=False) as session:
        yield session


def get_write_session(request: Request) -> Iterator[Session]:
    """FastAPI dependency: a write session (BEGIN IMMEDIATE). Commit last in the handler."""
    with Session(request.app.state.write_engine, expire_on_commit=False) as session:
        yield session
