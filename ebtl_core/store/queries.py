"""Reading the database: one run (by id or name, with its derived status), lists of runs filtered by
kind, status (``stale`` included), recipe or env pattern and tags, and a run's rows as typed pandas
frames (steps decoded from their blocks, a method's own step fields included). A part of
:class:`~ebtl_core.store.Store`."""

from __future__ import annotations

import fnmatch
import json
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import sqlalchemy as sa

from ebtl_core.lazy import lazy_module

from . import models as m
from .convert import frame, row_dict, series
from .errors import StoreError
from .liveness import LIVE_STATUSES, LIVENESS_COLUMNS, derived_status, now, stale_after_s
from .names import MAX_ID, check_tag

if TYPE_CHECKING:
    import numpy as np
    import pandas as pd
else:
    np = lazy_module("numpy", globals(), "np")


class Queries:
    """The :class:`~ebtl_core.store.Store` methods that read."""

    def resolve_run(self, ref: int | str) -> int:
        """The id of run ``ref`` (an id, a string of digits = id, or a name); StoreError if none."""
        return int(self.get_run(ref)["id"])

    def get_run(self, ref: int | str) -> dict[str, Any]:
        """A run as a dict of its columns. ``ref`` is an id, a digits-only string (an id), or a name."""
        if isinstance(ref, bool):
            raise StoreError(f"no run '{ref}'; see `ebtl list runs`")
        if isinstance(ref, (int, np.integer)):
            if not 0 <= int(ref) <= MAX_ID:   # no run has it (and the driver cannot even send it)
                raise StoreError(f"no run '{ref}'; see `ebtl list runs`")
            cond = m.runs.c.id == int(ref)
        else:
            text = str(ref).strip()
            digits = text.isascii() and text.isdigit()
            if digits and int(text) > MAX_ID:
                raise StoreError(f"no run '{text[:40]}{'...' if len(text) > 40 else ''}' (an id is below 2**63); "
                                 f"see `ebtl list runs`")
            cond = m.runs.c.id == int(text) if digits else m.runs.c.name == text
        with self._read() as conn:
            row = conn.execute(sa.select(*self._columns(m.runs)).where(cond)).first()
        if row is None:
            raise StoreError(f"no run '{ref}'; see `ebtl list runs`")
        run = row_dict(row)
        run["stored_status"] = run["status"]
        run["status"] = derived_status(run, now(), stale_after_s())
        return run

    # -- liveness ----------------------------------------------------------------------------------

    def segments(self, run_id: int) -> list[dict[str, Any]]:
        """A run's training segments in order: idx, start_step, started_at, git_rev, git_dirty and
        platform (a dict); empty for a run made before segments were recorded."""
        t = m.run_segments
        if t.name in self._absent_tables:
            return []
        with self._read() as conn:
            rows = conn.execute(sa.select(t).where(t.c.run_id == int(run_id)).order_by(t.c.idx)).all()
        out = []
        for row in rows:
            d = row_dict(row)
            d.pop("run_id", None)
            d["platform"] = json.loads(d["platform"])
            out.append(d)
        return out

    def list_runs(
        self,
        kind: str | None = None,
        status: str | Sequence[str] | None = None,
        recipe: str | None = None,
        method: str | None = None,
        env: str | None = None,
        *,
        columns: Sequence[str] | None = None,
        tags: Mapping[str, str | None] | None = None,
    ) -> pd.DataFrame:
        """Runs, oldest first: all columns (plus ``stored_status`` after ``status``), or only
        ``columns`` in the order given (any run column or ``stored_status``; an unknown name is refused
        with a StoreError listing the known ones). Asking for fewer columns reads less: ``ebtl list
        runs`` leaves out ``recipe_text``, a few KB per run.

        ``recipe`` matches a substring of recipe_path or name, or, when it holds ``*``, ``?`` or ``[``,
        the whole name or path as a shell-style pattern; ``env`` matches a substring of the canonical env
        label ('alt_goal' matches 'minigrid-alt_goal-target') or, with ``*``, ``?`` or ``[``, the whole
        label as a pattern; ``status`` may be one status or several, including the derived ``stale`` (a
        created/running run whose heartbeat is older than :func:`stale_after_s`; the frame's ``status``
        column holds the derived status and ``stored_status`` the one in the database); ``tags``
        ({key: value}) keeps the runs that have every one of these tags (a value of None: the key with
        any value). Unknown kinds or statuses are refused with a StoreError naming the accepted ones.
        :meth:`run_records` gives the same rows as plain dicts, without pandas."""
        names, rows = self._run_rows(kind, status, recipe, method, env, columns, tags)
        import pandas as pd

        data = list(zip(*rows)) if rows else [() for _ in names]
        out = pd.DataFrame({
            name: pd.Series(list(values), dtype=object) if name == "stored_status" else series(m.runs.c[name], values)
            for name, values in zip(names, data)
        })
        out.index = pd.RangeIndex(len(rows))
        return out

    def run_records(
        self,
        kind: str | None = None,
        status: str | Sequence[str] | None = None,
        recipe: str | None = None,
        method: str | None = None,
        env: str | None = None,
        *,
        columns: Sequence[str] | None = None,
        tags: Mapping[str, str | None] | None = None,
    ) -> list[dict[str, Any]]:
        """:meth:`list_runs` as a list of dicts (one per run, oldest first; plain Python values:
        timestamps as timezone-aware datetimes, NULL as None), built without pandas: for callers that
        only print or count, such as ``ebtl list runs``."""
        names, rows = self._run_rows(kind, status, recipe, method, env, columns, tags)
        return [dict(zip(names, row)) for row in rows]

    def _tag_filters(self, tags: Mapping[str, str | None]) -> list:
        """WHERE clauses: the run has each tag (key = value, or the key with any value for None)."""
        t = m.run_tags
        checked = [check_tag(k, v) for k, v in dict(tags).items()]
        if not checked:
            return []
        if "run_tags" in self._absent_tables:   # an older schema: no run has tags
            return [sa.false()]
        return [sa.exists().where(t.c.run_id == m.runs.c.id, t.c.key == k, *([] if v is None else [t.c.value == v]))
                for k, v in checked]

    def _run_rows(self, kind, status, recipe, method, env, columns, tags=None) -> tuple[list[str], list[tuple]]:
        """(column names, rows as tuples) for :meth:`list_runs` / :meth:`run_records`: one query of
        only the columns needed, the derived status, and the pattern filters."""
        r = m.runs.c
        all_names = [c.name for c in m.runs.columns]
        if columns is None:
            at = all_names.index("status") + 1
            out = all_names[:at] + ["stored_status"] + all_names[at:]
        else:
            out = list(dict.fromkeys([columns] if isinstance(columns, str) else columns))
            unknown = [c for c in out if c not in all_names and c != "stored_status"]
            if unknown:
                raise StoreError(
                    f"unknown run column(s) {', '.join(map(str, unknown))}; known: {', '.join(all_names)}, stored_status"
                )
        wanted: list[str] | None = None
        filters = []
        if kind is not None:
            if kind not in m.RUN_KINDS:
                raise StoreError(f"unknown run kind '{kind}'; expected one of {', '.join(m.RUN_KINDS)}")
            filters.append(r.kind == kind)
        if status is not None:
            wanted = [status] if isinstance(status, str) else list(status)
            bad = [s for s in wanted if s not in m.LISTABLE_STATUSES]
            if bad:
                raise StoreError(
                    f"unknown run status '{bad[0]}'; expected one of {', '.join(m.LISTABLE_STATUSES)}"
                )
            stored = set(wanted) - {"stale"}
            if "stale" in wanted:
                stored |= set(LIVE_STATUSES)
            filters.append(r.status.in_(sorted(stored)))
        if method is not None:
            filters.append(r.method == method)
        if tags:
            filters.extend(self._tag_filters(tags))
        env_glob = env is not None and any(c in env for c in "*?[")
        if env is not None and not env_glob:
            # a substring of the canonical label: 'alt_goal' matches minigrid-alt_goal-target
            filters.append(r.env.contains(env, autoescape=True))
        is_glob = recipe is not None and any(c in recipe for c in "*?[")
        if recipe is not None and not is_glob:
            filters.append(
                sa.or_(r.recipe_path.contains(recipe, autoescape=True), r.name.contains(recipe, autoescape=True))
            )
        # read only what is asked for, what decides the derived status, and what the patterns match
        needed = {c for c in out if c != "stored_status"}
        derive = "status" in out or "stored_status" in out or wanted is not None
        if derive:
            needed.update(LIVENESS_COLUMNS)
        if is_glob:
            needed.update(("name", "recipe_path"))
        if env_glob:
            needed.add("env")
        read = [name for name in all_names if name in needed]  # table order
        by_name = {c.name: c for c in self._columns(m.runs)}
        stmt = sa.select(*(by_name[name] for name in read)).where(*filters).order_by(r.id)
        with self._read() as conn:
            fetched = conn.execute(stmt).all()
        records = [dict(zip(read, row)) for row in fetched]
        if derive and records:
            at, threshold = now(), stale_after_s()
            for rec in records:
                rec["stored_status"] = rec["status"]
                rec["status"] = derived_status(rec, at, threshold)
        if wanted is not None:
            records = [rec for rec in records if rec["status"] in wanted]
        if is_glob:  # shell-style pattern over the whole name or path (fnmatch: * ? [seq] [!seq])
            records = [rec for rec in records if fnmatch.fnmatchcase(str(rec["name"]), recipe)
                       or fnmatch.fnmatchcase(str(rec["recipe_path"] or ""), recipe)]
        if env_glob:
            records = [rec for rec in records if fnmatch.fnmatchcase(str(rec["env"]), env)]
        return out, [tuple(rec[name] for name in out) for rec in records]

    def _select_frame(self, stmt, cols: Sequence[sa.Column], *, raw: bool = False) -> pd.DataFrame:
        """Run ``stmt`` and build a typed frame. ``raw`` (SQLite, columns without result processing
        beyond bool/int/float): fetch through the driver, skipping SQLAlchemy's per-row processing,
        which about doubles read speed for the steps table."""
        with self._read() as conn:
            if raw and self._raw_executemany:
                compiled = stmt.compile(dialect=conn.dialect)
                params = [compiled.params[k] for k in (compiled.positiontup or ())]
                cursor = conn.connection.driver_connection.execute(str(compiled), params)
                try:
                    rows = cursor.fetchall()
                finally:
                    cursor.close()
            else:
                rows = conn.execute(stmt).all()
        return frame(rows, cols)

    def evaluations(self, run_id: int) -> pd.DataFrame:
        t = m.evaluations
        return self._select_frame(
            sa.select(t).where(t.c.run_id == int(run_id)).order_by(t.c.step, t.c.id), list(t.columns)
        )

    def checkpoints(self, run_id: int) -> pd.DataFrame:
        t = m.checkpoints
        return self._select_frame(sa.select(t).where(t.c.run_id == int(run_id)).order_by(t.c.step), list(t.columns))

    def episodes(self, run_id: int) -> pd.DataFrame:
        t = m.episodes
        return self._select_frame(
            sa.select(t).where(t.c.run_id == int(run_id)).order_by(t.c.global_step, t.c.env_index, t.c.id),
            list(t.columns),
        )

    def metrics(self, run_id: int, names: str | Sequence[str] | None = None) -> pd.DataFrame:
        """Scalar metrics in long form (id, run_id, step, name, value); optionally only ``names``."""
        t = m.metrics
        stmt = sa.select(t).where(t.c.run_id == int(run_id))
        if names is not None:
            stmt = stmt.where(t.c.name.in_([names] if isinstance(names, str) else list(names)))
        return self._select_frame(stmt.order_by(t.c.step, t.c.name, t.c.id), list(t.columns))

    def steps(
        self,
        run_id: int,
        columns: Sequence[str] | None = None,
        *,
        start: int | None = None,
        stop: int | None = None,
    ) -> pd.DataFrame:
        """Per-step rows ordered by (global_step, env_index). The frame always starts with global_step
        and env_index, followed by ``columns`` (default: all other columns; run_id is left out).
        ``start <= global_step < stop`` when given. Nullable booleans come back as pandas 'boolean'
        (True/False/<NA>), floats with NULL as NaN. A method's own fields (``Method.step_fields``) are
        columns too: by name, and after the standard ones when ``columns`` is None."""
        from ebtl_core.store import blocks
        keys = ["global_step", "env_index"]
        t = m.step_blocks
        if t.name in self._absent_tables:  # a database older than 0006, opened read-only
            wanted = [c for c in (columns or m.STEP_COLUMNS) if c not in keys]
            unknown = sorted(set(wanted) - set(m.STEP_COLUMNS))
            if unknown:
                raise StoreError(f"unknown step column(s) {', '.join(unknown)}; known: {', '.join(m.STEP_COLUMNS)}")
            return self._legacy_steps(int(run_id), [*keys, *dict.fromkeys(wanted)], start, stop)
        stmt = sa.select(t.c.data).where(t.c.run_id == int(run_id))
        if start is not None:
            stmt = stmt.where(t.c.stop_step > int(start))
        if stop is not None:
            stmt = stmt.where(t.c.start_step < int(stop))
        with self._read() as conn:
            data = [bytes(d) for d in conn.execute(stmt.order_by(t.c.start_step)).scalars().all()]
        keys_and_std = [*keys, *(c for c in (columns or m.STEP_COLUMNS) if c not in keys and c in m.STEP_COLUMNS)]
        parts = []
        for blob in data:  # with every field of a method's own the block holds (columns named or not)
            part = blocks.decode(blob, keys_and_std, extras=True)
            if start is not None or stop is not None:
                g = part["global_step"][0]
                keep = np.ones(len(g), bool)
                if start is not None:
                    keep &= g >= int(start)
                if stop is not None:
                    keep &= g < int(stop)
                if not keep.all():
                    part = blocks.select(part, keep)
            parts.append(part)
        extras = {k: blocks.kind_of(v) for part in parts for k, (v, _) in part.items() if k not in m.STEP_COLUMNS}
        if columns is None:
            wanted = [c for c in m.STEP_COLUMNS if c not in keys] + sorted(extras)
        else:
            wanted = [c for c in columns if c not in keys]
            unknown = sorted(set(wanted) - set(m.STEP_COLUMNS) - set(extras))
            if unknown:
                own = f"; this run's own: {', '.join(sorted(extras))}" if extras else ""
                raise StoreError(f"unknown step column(s) {', '.join(unknown)}; known: {', '.join(m.STEP_COLUMNS)}{own}")
        names = [*keys, *dict.fromkeys(wanted)]
        for part in parts:  # a block from before a field existed: NULL there
            for k in extras:
                if k not in part:
                    n = len(part["global_step"][0])
                    part[k] = (np.zeros(n, blocks.DTYPES[extras[k]]), np.ones(n, bool))
        return blocks.frame(parts, names, extras)

    def _legacy_steps(self, run_id: int, names: list[str], start: int | None, stop: int | None) -> pd.DataFrame:
        """Step rows of a database still at revision 0001-0005 (a row per step in ``steps``), read-only:
        the same frame as from blocks; columns its revision lacks read NULL."""
        from ebtl_core.store import blocks
        with self._read() as conn:
            have = {c["name"] for c in sa.inspect(conn).get_columns("steps")}
            t = sa.table("steps", *[sa.column(c) for c in ["run_id", *have]])
            stmt = sa.select(*[t.c[c] for c in names if c in have]).where(t.c.run_id == run_id)
            if start is not None:
                stmt = stmt.where(t.c.global_step >= int(start))
            if stop is not None:
                stmt = stmt.where(t.c.global_step < int(stop))
            rows = conn.execute(stmt.order_by(t.c.global_step, t.c.env_index)).all()
        where = {c: i for i, c in enumerate(c for c in names if c in have)}
        part = {}
        for name in names:
            values = np.array([r[where[name]] for r in rows] if name in have else [None] * len(rows), dtype=object)
            mask = np.equal(values, None)
            filled = np.where(mask, 0, values).astype(blocks.DTYPES[blocks.COLUMNS[name]])
            part[name] = (filled, mask if mask.any() else None)
        return blocks.frame([part], names)

    def guidance_counts(self, run_id: int) -> dict[str, int]:
        """A run's step counts for :func:`~ebtl_core.analysis.metrics.guidance_summary_of_counts`, counted
        from the counts each step block keeps beside its bytes (a SUM, nothing decoded): ``steps``, ``recorded``
        (steps with a guided value), ``guided``, ``correct`` (guided in a familiar state), ``incorrect``
        (guided elsewhere), ``familiar``. A NULL guided / familiar counts as False."""
        if m.step_blocks.name in self._absent_tables:  # older than 0006, read-only: count the rows
            df = self.steps(run_id, ["guided", "familiar"])
            guided, familiar = df["guided"].fillna(False).to_numpy(bool), df["familiar"].fillna(False).to_numpy(bool)
            return {"steps": len(df), "recorded": int(df["guided"].notna().sum()), "guided": int(guided.sum()),
                    "correct": int((guided & familiar).sum()), "incorrect": int((guided & ~familiar).sum()),
                    "familiar": int(familiar.sum())}
        t = m.step_blocks
        names = ("steps", "recorded", "guided", "correct", "incorrect", "familiar")
        stmt = sa.select(*[sa.func.coalesce(sa.func.sum(c), 0) for c in
                           (t.c.rows, t.c.recorded, t.c.guided, t.c.correct, t.c.incorrect, t.c.familiar)]
                         ).where(t.c.run_id == int(run_id))
        with self._read() as conn:
            row = conn.execute(stmt).one()
        return dict(zip(names, map(int, row)))

    def energy_scores(self, run_id: int) -> np.ndarray:
        """The teacher's stored energy scores (float64, in idx order; empty if none)."""
        t = m.energy_scores
        with self._read() as conn:
            values = conn.execute(sa.select(t.c.phi).where(t.c.run_id == int(run_id)).order_by(t.c.idx)).scalars().all()
        return np.array(values, dtype=np.float64)

    def ood_scores(self, run_id: int) -> pd.DataFrame:
        """A teacher's stored OOD-set scores: columns idx (int64), phi (float64), familiar (bool), in
        idx order; empty if none."""
        t = m.ood_scores
        cols = [t.c.idx, t.c.phi, t.c.familiar]
        if t.name in self._absent_tables:
            return frame([], cols)
        return self._select_frame(sa.select(*cols).where(t.c.run_id == int(run_id)).order_by(t.c.idx), cols, raw=True)

    def latest_checkpoint(self, run_id: int) -> dict[str, Any] | None:
        """The checkpoint with the highest step, as a dict, or None."""
        t = m.checkpoints
        with self._read() as conn:
            row = conn.execute(
                sa.select(t).where(t.c.run_id == int(run_id)).order_by(t.c.step.desc()).limit(1)
            ).first()
        return None if row is None else row_dict(row)
