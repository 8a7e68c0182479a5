"""step_blocks: a run's step records as compressed columnar blocks, in place of a row per step

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-20

Written by hand. ``steps`` (a row per run, global step and env copy; 55-70 bytes each on SQLite) becomes
``step_blocks``: one row per stretch of global steps, its columns typed Arrow arrays in one
zstd-compressed Arrow IPC stream (ebtl_core/store/blocks.py, whose ``FORMAT`` each block records), with
the stretch's guidance counts beside the bytes.

The upgrade converts every run's rows, in (global_step, env_index) order, into blocks of about
``BLOCK_ROWS`` rows that never split a global step, then drops ``steps``: the frames read back are the
same (values, NULLs and order). The downgrade does the reverse.
"""
from typing import Sequence, Union

import sqlalchemy as sa
from alembic import op

# revision identifiers, used by Alembic.
revision: str = "0006"
down_revision: Union[str, Sequence[str], None] = "0005"
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None

BLOCK_ROWS = 8192
COLUMNS = ("global_step", "env_index", "episode_step", "phi", "tau", "delta", "in_distribution", "guided",
           "familiar", "correct", "action", "reward", "done", "cell_x", "cell_y", "facing")
BOOLS = ("in_distribution", "guided", "familiar", "correct", "done")
INTS = ("global_step", "env_index", "episode_step", "action", "cell_x", "cell_y", "facing")


def _blocks_table():
    return sa.table("step_blocks", *[sa.column(c) for c in (
        "run_id", "start_step", "stop_step", "rows", "recorded", "guided", "correct", "incorrect", "familiar", "data")])


def _steps_table():
    return sa.table("steps", sa.column("run_id"), *[sa.column(c) for c in COLUMNS])


def _columns(rows: list) -> dict:
    """Rows (tuples in COLUMNS order, None for NULL) -> the object arrays add_steps takes."""
    import numpy as np
    out = {}
    for i, name in enumerate(COLUMNS):
        values = [r[i] for r in rows]
        if all(v is None for v in values):
            continue
        arr = np.array(values, dtype=object)
        if not any(v is None for v in values):
            arr = arr.astype(bool if name in BOOLS else np.int64 if name in INTS else np.float64)
        out[name] = arr
    return out


def upgrade() -> None:
    """Upgrade schema."""
    from ebtl_core.store import blocks

    op.create_table(
        "step_blocks",
        sa.Column("run_id", sa.Integer(), sa.ForeignKey("runs.id", name="fk_step_blocks_run_id_runs", ondelete="CASCADE"),
                  nullable=False),
        sa.Column("start_step", sa.BigInteger(), nullable=False),
        sa.Column("stop_step", sa.BigInteger(), nullable=False),
        sa.Column("rows", sa.Integer(), nullable=False),
        sa.Column("recorded", sa.Integer(), nullable=False),
        sa.Column("guided", sa.Integer(), nullable=False),
        sa.Column("correct", sa.Integer(), nullable=False),
        sa.Column("incorrect", sa.Integer(), nullable=False),
        sa.Column("familiar", sa.Integer(), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.PrimaryKeyConstraint("run_id", "start_step", name="pk_step_blocks"),
    )
    conn = op.get_bind()
    steps, out = _steps_table(), _blocks_table()
    run_ids = conn.execute(sa.select(steps.c.run_id).distinct().order_by(steps.c.run_id)).scalars().all()

    def flush(run_id, rows):
        cols, _ = blocks.check_columns("convert steps", _columns(rows))
        data, facts = blocks.encode(blocks.sort_rows(cols))
        conn.execute(out.insert().values(run_id=run_id, data=data, **facts))

    for run_id in run_ids:
        result = conn.execution_options(stream_results=True).execute(
            sa.select(*[steps.c[c] for c in COLUMNS]).where(steps.c.run_id == run_id)
            .order_by(steps.c.global_step, steps.c.env_index))
        pending: list = []
        for row in result:
            if len(pending) >= BLOCK_ROWS and row[0] != pending[-1][0]:  # never split a global step
                flush(run_id, pending)
                pending = []
            pending.append(tuple(row))
        if pending:
            flush(run_id, pending)
    op.drop_table("steps")


def downgrade() -> None:
    """Downgrade schema."""
    from ebtl_core.store import blocks

    op.create_table(
        "steps",
        sa.Column("run_id", sa.Integer(), sa.ForeignKey("runs.id", name="fk_steps_run_id_runs", ondelete="CASCADE"),
                  nullable=False),
        sa.Column("global_step", sa.BigInteger(), nullable=False),
        sa.Column("env_index", sa.Integer(), nullable=False),
        sa.Column("episode_step", sa.Integer(), nullable=False),
        sa.Column("phi", sa.Float(), nullable=True),
        sa.Column("tau", sa.Float(), nullable=True),
        sa.Column("delta", sa.Float(), nullable=True),
        sa.Column("in_distribution", sa.Boolean(), nullable=True),
        sa.Column("guided", sa.Boolean(), nullable=True),
        sa.Column("familiar", sa.Boolean(), nullable=True),
        sa.Column("correct", sa.Boolean(), nullable=True),
        sa.Column("action", sa.Integer(), nullable=False),
        sa.Column("reward", sa.Float(), nullable=False),
        sa.Column("done", sa.Boolean(), nullable=False),
        sa.Column("cell_x", sa.Integer(), nullable=True),
        sa.Column("cell_y", sa.Integer(), nullable=True),
        sa.Column("facing", sa.Integer(), nullable=True),
        sa.PrimaryKeyConstraint("run_id", "global_step", "env_index", name="pk_steps"),
        sqlite_with_rowid=False,
    )
    conn = op.get_bind()
    src, steps = _blocks_table(), _steps_table()
    for run_id, data in conn.execute(sa.select(src.c.run_id, src.c.data).order_by(src.c.run_id, src.c.start_step)):
        part = blocks.decode(bytes(data), COLUMNS)
        n = len(part["global_step"][0])
        rows = []
        for i in range(n):
            row = {"run_id": run_id}
            for name, (values, mask) in part.items():
                row[name] = None if mask is not None and mask[i] else (
                    bool(values[i]) if name in BOOLS else int(values[i]) if name in INTS else float(values[i]))
            rows.append(row)
        if rows:
            conn.execute(steps.insert(), rows)
    op.drop_table("step_blocks")
