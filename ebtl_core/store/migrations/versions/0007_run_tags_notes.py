"""run_tags and runs.note: metadata about a run that is not its identity

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-21

Written by hand. What it adds:

- ``run_tags`` (run_id, key, value): free-form labels of a run (``ebtl tag RUN key=value``), one value
  per key and run. They never enter the run's identity (the resolved recipe and its hash); deleting
  the run deletes them (ON DELETE CASCADE, and ``Store.delete_run`` says so itself).
- ``runs.note``: a line or paragraph about the run (``--note`` at start, ``ebtl note RUN TEXT``); NULL
  for none.

Only additions (ADD COLUMN, a new table), so an old database keeps every row. The downgrade drops the
column with plain ``DROP COLUMN`` (SQLite >= 3.35), as 0002 and 0005 do.
"""
from typing import Sequence, Union

import sqlalchemy as sa
from alembic import op

# revision identifiers, used by Alembic.
revision: str = "0007"
down_revision: Union[str, Sequence[str], None] = "0006"
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None


def upgrade() -> None:
    """Upgrade schema."""
    op.add_column("runs", sa.Column("note", sa.Text(), nullable=True))
    op.create_table(
        "run_tags",
        sa.Column(
            "run_id",
            sa.Integer(),
            sa.ForeignKey("runs.id", name="fk_run_tags_run_id_runs", ondelete="CASCADE"),
            nullable=False,
        ),
        sa.Column("key", sa.String(64), nullable=False),
        sa.Column("value", sa.Text(), nullable=False),
        sa.PrimaryKeyConstraint("run_id", "key", name="pk_run_tags"),
    )


def downgrade() -> None:
    """Downgrade schema."""
    op.drop_table("run_tags")
    op.drop_column("runs", "note")
