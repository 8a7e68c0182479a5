"""steps.cell_x, steps.cell_y, steps.facing: the agent's cell and facing in every step row

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-14

Written by hand and frozen, like 0001 and 0002. Three nullable integer columns on ``steps``:

- ``cell_x``, ``cell_y``: the agent's grid cell in the state the row describes, x = column and
  y = row counted from the top-left cell (``info["agent_cell"]``, ebtl_core/envs/base.py);
- ``facing``: the agent's facing there, 0 right, 1 down, 2 left, 3 up (``info["agent_dir"]``).

Only additions (``ALTER TABLE ... ADD COLUMN``, no rebuild of the big WITHOUT ROWID table), so an old
database keeps every row; rows recorded before this revision read NULL there, which is how the
heatmap analysis tells a run recorded without agent cells. The downgrade drops them with plain
``DROP COLUMN`` (SQLite >= 3.35), not a batch rebuild.
"""
from typing import Sequence, Union

import sqlalchemy as sa
from alembic import op

# revision identifiers, used by Alembic.
revision: str = "0003"
down_revision: Union[str, Sequence[str], None] = "0002"
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None

COLUMNS = ("cell_x", "cell_y", "facing")


def upgrade() -> None:
    """Upgrade schema."""
    for column in COLUMNS:
        op.add_column("steps", sa.Column(column, sa.Integer(), nullable=True))


def downgrade() -> None:
    """Downgrade schema."""
    for column in reversed(COLUMNS):
        op.drop_column("steps", column)
