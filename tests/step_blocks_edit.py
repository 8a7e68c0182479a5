"""Tests that damage or age a stored run on purpose edit its step rows here: each block decoded,
changed by ``change(part)`` (a dict of column -> (values, null mask)), and written back in place."""
import numpy as np
import sqlalchemy as sa

from ebtl_core.store import blocks, models


def edit_step_blocks(conn, change, run_id=None) -> None:
    t = models.step_blocks
    stmt = sa.select(t.c.run_id, t.c.start_step, t.c.data)
    if run_id is not None:
        stmt = stmt.where(t.c.run_id == run_id)
    for rid, start, data in conn.execute(stmt).all():
        part = blocks.decode(bytes(data), list(models.STEP_COLUMNS))
        part = change(part) or part
        part = {k: v for k, v in part.items() if not (v[1] is not None and v[1].all())}
        new, _ = blocks.encode(part)
        conn.execute(sa.update(t).where(t.c.run_id == rid, t.c.start_step == start).values(data=new))


def set_null(*columns):
    """A change that makes ``columns`` NULL in every row."""
    def change(part):
        for c in columns:
            values = part[c][0]
            part[c] = (values, np.ones(len(values), bool))
    return change
