"""meta table with the database UUID; runs.pid/host/quantile/tau; ood_scores

Revision ID: 0002
Revises: 0001
Create Date: 2026-05-20

Written by hand and frozen, like 0001. What it adds:

- ``meta`` (key, value): one row ``database_id`` = a fresh UUID, made here, i.e. when this revision is
  first applied to a database (a new database, or an old one being upgraded). Artifacts live under
  ``ebtl-artifacts/<database_id>/`` so two databases never share checkpoint files.
- ``runs.pid``, ``runs.host``: the process that last marked the run running / sent a heartbeat.
- ``runs.quantile``, ``runs.tau``: a transfer run's resolved energy quantile q and threshold tau.
- ``ood_scores`` (run_id, idx, phi, familiar): a teacher's energy scores on its fixed OOD set.

Only additions: on SQLite, ``ALTER TABLE ... ADD COLUMN`` (no table rebuild), so an old database
keeps every row. ``runs.name`` is unique since 0001 (``uq_runs_name``), so no name can be duplicated
and nothing needs renaming here.
"""
import uuid
from typing import Sequence, Union

import sqlalchemy as sa
from alembic import op

# revision identifiers, used by Alembic.
revision: str = "0002"
down_revision: Union[str, Sequence[str], None] = "0001"
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None


def upgrade() -> None:
    """Upgrade schema."""
    meta = op.create_table(
        "meta",
        sa.Column("key", sa.String(64), nullable=False),
        sa.Column("value", sa.Text(), nullable=False),
        sa.PrimaryKeyConstraint("key", name="pk_meta"),
    )
    op.bulk_insert(meta, [{"key": "database_id", "value": str(uuid.uuid4())}])

    op.add_column("runs", sa.Column("pid", sa.Integer(), nullable=True))
    op.add_column("runs", sa.Column("host", sa.String(255), nullable=True))
    op.add_column("runs", sa.Column("quantile", sa.Float(), nullable=True))
    op.add_column("runs", sa.Column("tau", sa.Float(), nullable=True))

    op.create_table(
        "ood_scores",
        sa.Column(
            "run_id",
            sa.Integer(),
            sa.ForeignKey("runs.id", name="fk_ood_scores_run_id_runs", ondelete="CASCADE"),
            nullable=False,
        ),
        sa.Column("idx", sa.Integer(), nullable=False),
        sa.Column("phi", sa.Float(), nullable=False),
        sa.Column("familiar", sa.Boolean(), nullable=False),
        sa.PrimaryKeyConstraint("run_id", "idx", name="pk_ood_scores"),
        sqlite_with_rowid=False,
    )


def downgrade() -> None:
    """Downgrade schema."""
    op.drop_table("ood_scores")
    # Plain DROP COLUMN (SQLite >= 3.35 does it in place). Not batch mode: rebuilding ``runs`` would
    # DROP the old table, and with foreign_keys=ON that cascades into every child table.
    for column in ("tau", "quantile", "host", "pid"):
        op.drop_column("runs", column)
    op.drop_table("meta")
