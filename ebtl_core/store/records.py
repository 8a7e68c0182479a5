"""A run's recorded rows: step blocks (``blocks.py``'s codec; small per-rollout blocks merged as they
fill), episodes, evaluations, metrics, checkpoints, the teacher's energy and OOD scores, training
segments, and cutting a run back to a checkpoint. Bulk rows take the driver's fastest route (SQLite
multi-row ``executemany``, PostgreSQL ``COPY``). A part of :class:`~ebtl_core.store.Store`."""

from __future__ import annotations

import itertools
import json
import math
import os
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import sqlalchemy as sa
from sqlalchemy import exc as sa_exc
from sqlalchemy.engine import Connection

from ebtl_core.lazy import lazy_module

from . import models as m
from .convert import column_lists, host_array, to_json
from .errors import StoreError, reason
from .liveness import now

if TYPE_CHECKING:
    import numpy as np
else:
    np = lazy_module("numpy", globals(), "np")

#: Step rows a step block holds once a run's small per-rollout blocks are merged (recipe train.record_flush).
BLOCK_ROWS = 8192
# add_steps' two statements, built once (it runs once per rollout)
_NEAR_BLOCKS = sa.select(m.step_blocks.c.start_step, m.step_blocks.c.stop_step, m.step_blocks.c.rows).where(
    m.step_blocks.c.run_id == sa.bindparam("run"),
    sa.or_(m.step_blocks.c.rows < sa.bindparam("small"),
           sa.and_(m.step_blocks.c.start_step < sa.bindparam("stop"), m.step_blocks.c.stop_step > sa.bindparam("start"))))
_INSERT_BLOCK = m.step_blocks.insert()
_SQLITE_ROWS_PER_INSERT = 64


class Records:
    """The :class:`~ebtl_core.store.Store` methods that record a run's rows."""

    def add_checkpoint(self, run_id: int, step: int, path: str | os.PathLike, sha256: str) -> int:
        """Record a checkpoint file; a second one at the same (run, step) replaces the first."""
        run_id, step = int(run_id), int(step)
        with self._write(f"add checkpoint of run {run_id}") as conn:
            self._require_run(conn, run_id, "add checkpoint")
            t = m.checkpoints
            conn.execute(sa.delete(t).where(t.c.run_id == run_id, t.c.step == step))
            result = conn.execute(
                sa.insert(t).values(run_id=run_id, step=step, path=str(path), sha256=sha256, created_at=now())
            )
            return int(result.inserted_primary_key[0])

    def add_evaluation(
        self,
        run_id: int,
        step: int,
        *,
        episodes: int,
        mean_return: float,
        std_return: float,
        success_rate: float | None = None,
        extra: Any = None,
    ) -> int:
        """Record one evaluation; ``extra`` is any JSON-serialisable value (stored as JSON text)."""
        run_id = int(run_id)
        values = dict(
            run_id=run_id,
            step=int(step),
            episodes=int(episodes),
            mean_return=float(mean_return),
            std_return=float(std_return),
            success_rate=None if success_rate is None else float(success_rate),
            extra=to_json(extra),
        )
        with self._write(f"add evaluation of run {run_id}") as conn:
            self._require_run(conn, run_id, "add evaluation")
            return int(conn.execute(sa.insert(m.evaluations).values(**values)).inserted_primary_key[0])

    def add_episodes(self, run_id: int, rows: Mapping[str, Any]) -> int:
        """Record finished episodes, given as columns global_step, env_index, ret, length and optionally
        success (float, NaN/None = unknown) and extra (a list of JSON-serialisable values). Returns the
        number of rows written."""
        return self._insert_columns("add episodes", m.episodes, int(run_id), rows, m.EPISODE_REQUIRED)

    def add_metrics(self, run_id: int, step: int, values: Mapping[str, float]) -> int:
        """Record scalar metrics (name -> value) at ``step``; NaN is stored as NULL."""
        run_id, step = int(run_id), int(step)
        rows = []
        for name, value in values.items():
            v = float(value) if value is not None else None
            rows.append({"run_id": run_id, "step": step, "name": str(name), "value": None if v is None or math.isnan(v) else v})
        if not rows:
            return 0
        with self._write(f"add metrics of run {run_id}") as conn:
            self._require_run(conn, run_id, "add metrics")
            conn.execute(sa.insert(m.metrics), rows)
        return len(rows)

    def add_steps(self, run_id: int, columns: Mapping[str, Any], block_rows: int = BLOCK_ROWS,
                  extras: Mapping[str, str] | None = None) -> int:
        """Record a batch of per-step rows given as equal-length 1-D arrays (numpy, lists, or CPU tensors),
        stored as a compressed columnar block (ebtl_core/store/blocks.py). Each batch is written (and
        readable) at once; once a run's small trailing blocks hold ``block_rows`` rows together, the same
        transaction merges them into one (small blocks cost more bytes a row), and
        :meth:`compact_steps` merges the rest when the run ends.

        Required: global_step, env_index, episode_step, action, reward, done. Optional (missing or None
        -> NULL; NaN in a float column -> NULL): phi, tau, delta, in_distribution, guided, familiar,
        correct, cell_x, cell_y, facing (None entries of an object array -> NULL), and the columns named
        in ``extras`` (a method's own fields, name -> kind "f" / "i" / "b": ``Method.step_fields``). A 0-d
        value is broadcast to every row. One transaction per call; returns the row count. A batch that repeats
        a (global_step, env_index), or whose global steps overlap rows already recorded for the run,
        raises StoreError and writes nothing.
        """
        from ebtl_core.store import blocks
        run_id = int(run_id)
        try:
            cols, n = blocks.check_columns("add steps", columns, extras)
        except blocks.BlockError as err:
            raise StoreError(str(err)) from None
        if n == 0:
            return 0
        cols = blocks.sort_rows(cols)
        g, e = cols["global_step"][0], cols["env_index"][0]
        if n > 1 and bool(np.any((g[1:] == g[:-1]) & (e[1:] == e[:-1]))):
            raise StoreError(f"cannot add steps: a (global_step, env_index) repeats within the batch for run {run_id}; "
                             f"nothing was written")
        data, facts = blocks.encode(cols, compress=n >= block_rows)
        with self._write(f"add steps of run {run_id}") as conn:
            # one query for both: blocks the new one overlaps, and the run's small blocks (to merge)
            near = conn.execute(_NEAR_BLOCKS, {"run": run_id, "start": facts["start_step"], "stop": facts["stop_step"],
                                               "small": block_rows}).all()
            if any(start < facts["stop_step"] and stop > facts["start_step"] for start, stop, _ in near):
                raise StoreError(
                    f"cannot add steps: rows already recorded for run {run_id} in global steps "
                    f"[{facts['start_step']}, {facts['stop_step']}); nothing was written (on resume, call "
                    f"truncate_after(run_id, checkpoint_step) first)")
            if not near:
                self._require_run(conn, run_id, "add steps")  # the run's first block: is there a run?
            conn.execute(_INSERT_BLOCK, {"run_id": run_id, "data": data, **facts})
            small = [(int(start), int(rows)) for start, _, rows in near if rows < block_rows]
            if facts["rows"] < block_rows:
                small.append((facts["start_step"], facts["rows"]))
                if len(small) >= 2 and sum(r for _, r in small) >= block_rows:
                    self._merge_blocks(conn, run_id, [start for start, _ in small])
        return n

    def compact_steps(self, run_id: int, block_rows: int = BLOCK_ROWS) -> int:
        """Merge a run's trailing blocks smaller than ``block_rows`` (what its last rollouts leave,
        stored uncompressed) into one compressed block; returns how many blocks it replaced."""
        run_id = int(run_id)
        t = m.step_blocks
        with self._write(f"compact the step blocks of run {run_id}") as conn:
            small = conn.execute(sa.select(t.c.start_step).where(t.c.run_id == run_id, t.c.rows < block_rows)
                                 .order_by(t.c.start_step)).scalars().all()
            return self._merge_blocks(conn, run_id, [int(s) for s in small]) if small else 0

    def _merge_blocks(self, conn: Connection, run_id: int, starts: list[int]) -> int:
        from ebtl_core.store import blocks
        t = m.step_blocks
        data = conn.execute(sa.select(t.c.data).where(t.c.run_id == run_id, t.c.start_step.in_(starts))
                            .order_by(t.c.start_step)).scalars().all()
        data = [bytes(d) for d in data]
        names = list(m.STEP_COLUMNS) + sorted({k for d in data for k in blocks.field_kinds(d)})
        parts = [blocks.decode(d, names) for d in data]
        merged = {}
        for name in names:
            masks = [p[name][1] for p in parts]
            if all(mk is not None and mk.all() for mk in masks):
                continue  # NULL in every block: stays absent
            mask = None if all(mk is None for mk in masks) else np.concatenate(
                [np.zeros(len(p[name][0]), bool) if mk is None else mk for p, mk in zip(parts, masks)])
            merged[name] = (np.concatenate([p[name][0] for p in parts]), mask)
        new, facts = blocks.encode(blocks.sort_rows(merged))
        conn.execute(sa.delete(t).where(t.c.run_id == run_id, t.c.start_step.in_(starts)))
        conn.execute(t.insert().values(run_id=run_id, data=new, **facts))
        return len(starts)

    def _insert_columns(
        self, what: str, table: sa.Table, run_id: int, columns: Mapping[str, Any], required: Sequence[str]
    ) -> int:
        names, lists, n = column_lists(what, table, columns, required)
        if n == 0:
            return 0
        names = ["run_id", *names]
        rows = list(zip([run_id] * n, *lists))
        with self._write(f"{what} of run {run_id}") as conn:
            try:
                self._bulk_insert(conn, table, names, rows)
            except Exception as err:  # noqa: BLE001 - raw driver errors are not wrapped by SQLAlchemy
                if isinstance(err, StoreError):
                    raise
                text = reason(err)
                if "FOREIGN KEY" in text.upper() or "foreign key" in text:
                    raise StoreError(f"cannot {what}: no run with id {run_id}; see `ebtl list runs`") from None
                if "UNIQUE" in text.upper() or "duplicate key" in text:
                    raise StoreError(
                        f"cannot {what}: rows already recorded for run {run_id} ({text}); nothing was "
                        f"written (on resume, call truncate_after(run_id, checkpoint_step) first)"
                    ) from None
                if isinstance(err, (sa_exc.SQLAlchemyError, self._dbapi_error_types())):
                    raise StoreError(f"cannot {what}: {text}") from None
                raise
        return n

    def _bulk_insert(self, conn: Connection, table: sa.Table, names: Sequence[str], rows: list[tuple]) -> None:
        """Insert ``rows`` (tuples in ``names`` order) inside the caller's transaction, by the fastest
        route the driver offers: SQLite executemany; PostgreSQL+psycopg (3) COPY; else a Core insert
        (executemany / insertmanyvalues)."""
        quote = conn.dialect.identifier_preparer.quote
        column_list = ", ".join(quote(c) for c in names)
        if self._raw_executemany:
            # Multi-row VALUES (k rows per statement, executemany over the chunks) is ~30% faster than
            # one row per statement; k * width stays under 999, SQLite's oldest bound-parameter limit.
            width = len(names)
            one = f"({', '.join('?' * width)})"
            insert = f"INSERT INTO {quote(table.name)} ({column_list}) VALUES "
            driver = conn.connection.driver_connection
            k = max(1, min(_SQLITE_ROWS_PER_INSERT, 999 // width))
            full = len(rows) // k
            if full:
                flat = list(itertools.chain.from_iterable(rows[: full * k]))
                step = k * width
                driver.executemany(insert + ", ".join([one] * k), [flat[i : i + step] for i in range(0, full * step, step)])
            if full * k < len(rows):
                driver.executemany(insert + one, rows[full * k :])
        elif self._pg_copy:
            with conn.connection.driver_connection.cursor() as cursor:
                with cursor.copy(f"COPY {quote(table.name)} ({column_list}) FROM STDIN") as copy:
                    for row in rows:
                        copy.write_row(row)
        else:
            conn.execute(sa.insert(table), [dict(zip(names, r)) for r in rows])

    def add_energy_scores(self, run_id: int, phi: Any) -> int:
        """Store the teacher's energy scores of its own training states (idx 0..n-1), replacing any
        earlier set for the run. Returns n."""
        run_id = int(run_id)
        values = np.asarray(phi, dtype=np.float64).reshape(-1)
        if np.isnan(values).any():
            raise StoreError(f"cannot add energy scores of run {run_id}: phi contains NaN")
        with self._write(f"add energy scores of run {run_id}") as conn:
            self._require_run(conn, run_id, "add energy scores")
            t = m.energy_scores
            conn.execute(sa.delete(t).where(t.c.run_id == run_id))
            if values.size:
                rows = list(zip([run_id] * values.size, range(values.size), values.tolist()))
                self._bulk_insert(conn, t, ["run_id", "idx", "phi"], rows)
        return int(values.size)

    def add_segment(self, run_id: int, start_step: int, platform: dict[str, Any], git_rev: str | None = None,
                    git_dirty: bool | None = None) -> int:
        """Record that ``run_id`` starts (or resumes) training at ``start_step`` on ``platform`` (a JSON-able
        dict) with this code revision. Returns the segment's index (0 for the first start)."""
        run_id = int(run_id)
        t = m.run_segments
        with self._write(f"record a segment of run {run_id}") as conn:
            self._require_run(conn, run_id, "record a segment")
            last = conn.execute(sa.select(sa.func.max(t.c.idx)).where(t.c.run_id == run_id)).scalar()
            idx = 0 if last is None else int(last) + 1
            conn.execute(t.insert().values(run_id=run_id, idx=idx, start_step=int(start_step), started_at=now(),
                                           git_rev=git_rev, git_dirty=git_dirty,
                                           platform=json.dumps(platform, sort_keys=True)))
        return idx

    def add_ood_scores(self, run_id: int, phi: Any, familiar: Any) -> int:
        """Store a teacher's energy scores on its fixed OOD set of target states (idx 0..n-1) with their
        ground-truth ``familiar`` labels, replacing any earlier set for the run. Returns n."""
        run_id = int(run_id)
        what = f"add OOD scores of run {run_id}"
        values = np.asarray(host_array(phi), dtype=np.float64).reshape(-1)
        labels = np.asarray(host_array(familiar)).reshape(-1)
        if labels.shape != values.shape:
            raise StoreError(f"cannot {what}: phi has {values.size} values but familiar has {labels.size}")
        if np.isnan(values).any():
            raise StoreError(f"cannot {what}: phi contains NaN")
        if labels.dtype.kind not in "biu" and labels.size:
            raise StoreError(f"cannot {what}: familiar must be booleans, got dtype {labels.dtype}")
        with self._write(what) as conn:
            self._require_run(conn, run_id, "add OOD scores")
            t = m.ood_scores
            conn.execute(sa.delete(t).where(t.c.run_id == run_id))
            if values.size:
                rows = list(zip([run_id] * values.size, range(values.size), values.tolist(), (labels != 0).tolist()))
                self._bulk_insert(conn, t, ["run_id", "idx", "phi", "familiar"], rows)
        return int(values.size)

    def truncate_after(self, run_id: int, step: int) -> dict[str, int]:
        """Delete everything a run recorded after a checkpoint at ``step`` and clamp current_step to
        ``step``; one transaction. Returns the number of rows deleted per table.

        ``step`` counts env steps done. Step and episode rows carry the counter BEFORE their env step
        (``global_step`` in [0, step) belongs to the first ``step`` steps), so those with
        ``global_step >= step`` go; evaluations, metrics and checkpoints are recorded AT a step count,
        so those with ``step > step`` go."""
        run_id, step = int(run_id), int(step)
        deleted: dict[str, int] = {}
        with self._write(f"truncate run {run_id} after step {step}") as conn:
            self._require_run(conn, run_id, "truncate")
            deleted["steps"] = self._truncate_blocks(conn, run_id, step)
            for table, col in (
                (m.episodes, "global_step"),
                (m.evaluations, "step"),
                (m.metrics, "step"),
                (m.checkpoints, "step"),
            ):
                after = table.c[col] >= step if col == "global_step" else table.c[col] > step
                result = conn.execute(sa.delete(table).where(table.c.run_id == run_id, after))
                deleted[table.name] = int(result.rowcount)
            conn.execute(
                sa.update(m.runs).where(m.runs.c.id == run_id, m.runs.c.current_step > step).values(current_step=step)
            )
        return deleted

    def _truncate_blocks(self, conn: Connection, run_id: int, step: int) -> int:
        """Drop the step rows with global_step >= ``step``: whole blocks past it, and the tail of the one
        block that straddles it (decoded, cut and written back). Returns the rows dropped."""
        from ebtl_core.store import blocks
        t = m.step_blocks
        dropped = 0
        rows = conn.execute(sa.select(t.c.start_step, t.c.rows, t.c.data).where(
            t.c.run_id == run_id, t.c.stop_step > step)).all()
        for start, count, data in rows:
            conn.execute(sa.delete(t).where(t.c.run_id == run_id, t.c.start_step == start))
            if start >= step:
                dropped += int(count)
                continue
            part = blocks.decode(bytes(data), list(m.STEP_COLUMNS) + sorted(blocks.field_kinds(bytes(data))))
            keep = part["global_step"][0] < step
            dropped += int((~keep).sum())
            kept = {k: v for k, v in blocks.select(part, keep).items() if not (v[1] is not None and v[1].all())}
            new, facts = blocks.encode(kept)
            conn.execute(t.insert().values(run_id=run_id, data=new, **facts))
        return dropped

    # -- queries -----------------------------------------------------------------------------------
