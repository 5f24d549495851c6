"""ids never reused (AUTOINCREMENT); storage-failure retry columns on task

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-14

SQLite reuses the highest rowid after a delete unless the table is AUTOINCREMENT, and
AUTOINCREMENT can only be given when a table is created: job, task and scenario are
rebuilt (batch mode copies the rows), then each sequence is seeded from the highest id
ever used, including ids that survive only in the event table or as a folder under
``<data_dir>/jobs``. Foreign keys are switched off for the copy by ``migrations/env.py``.
"""
from pathlib import Path
from typing import Sequence, Union

import sqlalchemy as sa
from alembic import context, op

revision: str = '0002'
down_revision: Union[str, None] = '0001'
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None

TABLES = ("scenario", "job", "task")


def _job_ids_on_disk() -> int:
    data_dir = context.config.attributes.get("data_dir")
    jobs = Path(data_dir) / "jobs" if data_dir else None
    if jobs is None or not jobs.is_dir():
        return 0
    return max((int(p.name) for p in jobs.iterdir() if p.name.isdigit()), default=0)


def _highest_ids(conn) -> dict[str, int]:
    one = lambda sql: conn.exec_driver_sql(sql).scalar() or 0  # noqa: E731
    return {
        "scenario": one("SELECT MAX(id) FROM scenario"),
        "job": max(one("SELECT MAX(id) FROM job"), one("SELECT MAX(job_id) FROM event"),
                   one("SELECT MAX(job_id) FROM task"), _job_ids_on_disk()),
        "task": one("SELECT MAX(id) FROM task"),
    }


def _seed(conn, name: str, seq: int) -> None:
    conn.execute(sa.text("DELETE FROM sqlite_sequence WHERE name = :n"), {"n": name})
    conn.execute(sa.text("INSERT INTO sqlite_sequence (name, seq) VALUES (:n, :s)"), {"n": name, "s": seq})


def upgrade() -> None:
    conn = op.get_bind()
    highest = _highest_ids(conn)
    for name in TABLES:
        with op.batch_alter_table(name, recreate="always", table_kwargs={"sqlite_autoincrement": True}) as batch_op:
            if name == "task":
                batch_op.add_column(sa.Column("storage_failures", sa.Integer(), nullable=False, server_default="0"))
                batch_op.add_column(sa.Column("not_before", sa.Float(), nullable=True))
    for name in TABLES:
        _seed(conn, name, highest[name])


def downgrade() -> None:
    with op.batch_alter_table("task", recreate="always", table_kwargs={"sqlite_autoincrement": False}) as batch_op:
        batch_op.drop_column("not_before")
        batch_op.drop_column("storage_failures")
    for name in ("job", "scenario"):
        with op.batch_alter_table(name, recreate="always", table_kwargs={"sqlite_autoincrement": False}):
            pass
