"""run_segments: where each stretch of a run trained (numeric platform, code revision); runs.git_dirty

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-20

Written by hand and frozen, like 0001-0004. What it adds:

- ``run_segments`` (run_id, idx, start_step, started_at, git_rev, git_dirty, platform): one row each
  time a run starts training, at its first start and at every resume. ``platform`` is JSON: CPU model
  and vendor, torch's CPU capability (the vector ISA its kernels use), torch / numpy / BLAS versions,
  thread count, the kernel-forcing environment variables. Bit identity holds between segments of the
  same platform only; ``ebtl reproduce`` reads this to say what to expect.
- ``runs.git_dirty``: the checkout had uncommitted changes when the run was created (NULL: not a git
  checkout, or a run made before this revision).

Only additions, so an old database keeps every row; runs made before it have no segments.
"""
from typing import Sequence, Union

import sqlalchemy as sa
from alembic import op

# revision identifiers, used by Alembic.
revision: str = "0005"
down_revision: Union[str, Sequence[str], None] = "0004"
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None


def upgrade() -> None:
    """Upgrade schema."""
    op.add_column("runs", sa.Column("git_dirty", sa.Boolean(), nullable=True))
    op.create_table(
        "run_segments",
        sa.Column(
            "run_id",
            sa.Integer(),
            sa.ForeignKey("runs.id", name="fk_run_segments_run_id_runs", ondelete="CASCADE"),
            nullable=False,
        ),
        sa.Column("idx", sa.Integer(), nullable=False),
        sa.Column("start_step", sa.BigInteger(), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("git_rev", sa.String(64), nullable=True),
        sa.Column("git_dirty", sa.Boolean(), nullable=True),
        sa.Column("platform", sa.Text(), nullable=False),
        sa.PrimaryKeyConstraint("run_id", "idx", name="pk_run_segments"),
    )


def downgrade() -> None:
    """Downgrade schema."""
    op.drop_table("run_segments")
    op.drop_column("runs", "git_dirty")
