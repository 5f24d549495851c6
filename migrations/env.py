"""Alembic environment: SQLite with ``render_as_batch`` (ALTER via table copies)."""

from __future__ import annotations

from logging.config import fileConfig

from alembic import context
from sqlmodel import SQLModel

import app.models  # noqa: F401  (registers the tables on SQLModel.metadata)
from app.core.config import get_settings
from app.db import make_engine

config = context.config
if config.config_file_name is not None and config.attributes.get("configure_logging", True):
    fileConfig(config.config_file_name, disable_existing_loggers=False)

target_metadata = SQLModel.metadata


def _settings():
    data_dir = config.attributes.get("data_dir")
    return get_settings(data_dir=data_dir)


def run_migrations_offline() -> None:
    context.configure(url=_settings().database_url, target_metadata=target_metadata,
                      literal_binds=True, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _run(connection)
        return
    engine = make_engine(_settings())
    with engine.connect() as conn:
        _run(conn)
    engine.dispose()


def _run(connection) -> None:
    """Run the migrations with foreign keys off, as SQLite's table rebuilds need.

    Batch mode rebuilds a table by copy, drop and rename; with foreign keys on, the drop
    would cascade (a job's tasks deleted). The pragma only works outside a transaction,
    so it is set on the raw connection first, then restored.
    """
    raw = connection.connection.dbapi_connection
    in_tx = connection.in_transaction()
    if not in_tx:
        raw.execute("PRAGMA foreign_keys=OFF")
    try:
        context.configure(connection=connection, target_metadata=target_metadata, render_as_batch=True)
        with context.begin_transaction():
            context.run_migrations()
    finally:
        if not in_tx:
            if connection.in_transaction():
                connection.commit()
            raw.execute("PRAGMA foreign_keys=ON")


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
