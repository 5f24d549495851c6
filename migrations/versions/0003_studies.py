"""design studies: the study and study_cell tables

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-15

A study groups ordinary jobs (one per cell); nothing in job or task changes.
"""
from typing import Sequence, Union

import sqlalchemy as sa
import sqlmodel
from alembic import op

revision: str = '0003'
down_revision: Union[str, None] = '0002'
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None


def upgrade() -> None:
    op.create_table(
        'study',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('name', sqlmodel.sql.sqltypes.AutoString(length=64), nullable=False),
        sa.Column('mode', sqlmodel.sql.sqltypes.AutoString(length=16), nullable=False),
        sa.Column('trials', sa.Integer(), nullable=False),
        sa.Column('seed', sa.Integer(), nullable=False),
        sa.Column('spec_json', sa.Text(), nullable=False),
        sa.Column('axes_json', sa.Text(), nullable=False),
        sa.Column('cells_total', sa.Integer(), nullable=False),
        sa.Column('cancel_requested', sa.Boolean(), nullable=False),
        sa.Column('created_at', sqlmodel.sql.sqltypes.UTCDateTime(), nullable=False),
        sa.PrimaryKeyConstraint('id'),
        sqlite_autoincrement=True,
    )
    op.create_table(
        'study_cell',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('study_id', sa.Integer(), nullable=False),
        sa.Column('cell_index', sa.Integer(), nullable=False),
        sa.Column('job_id', sa.Integer(), nullable=True),
        sa.Column('values_json', sa.Text(), nullable=False),
        sa.ForeignKeyConstraint(['study_id'], ['study.id'], ondelete='CASCADE'),
        sa.ForeignKeyConstraint(['job_id'], ['job.id'], ondelete='SET NULL'),
        sa.PrimaryKeyConstraint('id'),
        sa.UniqueConstraint('study_id', 'cell_index', name='uq_study_cell_index'),
        sqlite_autoincrement=True,
    )
    with op.batch_alter_table('study_cell', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_study_cell_study_id'), ['study_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_study_cell_job_id'), ['job_id'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('study_cell', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_study_cell_job_id'))
        batch_op.drop_index(batch_op.f('ix_study_cell_study_id'))
    op.drop_table('study_cell')
    op.drop_table('study')
