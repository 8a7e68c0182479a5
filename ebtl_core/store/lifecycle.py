"""A run's row over its life: create it (a unique name chosen in the same transaction), set its status,
update its descriptive fields, delete it with its rows; its tags and note (metadata: never part of a
run's identity). A part of :class:`~ebtl_core.store.Store`."""

from __future__ import annotations

import math
import random
import time
from collections.abc import Mapping, Sequence
from typing import Any

import sqlalchemy as sa
from sqlalchemy import exc as sa_exc
from sqlalchemy.engine import Connection

from . import models as m
from .errors import StoreError, one_line
from .liveness import now, owner
from .names import check_name, check_note, check_tag


class _NameTaken(Exception):
    """Internal: a run name was taken by a concurrent transaction (retry with a fresh choice)."""

    def __init__(self, name: str, suggestion: str):
        super().__init__(name)
        self.name, self.suggestion = name, suggestion


def _is_unique_violation(err: BaseException) -> bool:
    text = str(getattr(err, "orig", err))
    return "UNIQUE constraint failed" in text or "duplicate key" in text or "uq_runs_name" in text



class Lifecycle:
    """The :class:`~ebtl_core.store.Store` methods of a run's own row, its tags and its note."""

    def create_run(
        self,
        *,
        kind: str,
        name: str,
        env: str,
        seed: int,
        recipe_text: str,
        recipe_hash: str,
        total_steps: int,
        method: str | None = None,
        teacher_run_id: int | None = None,
        recipe_path: str | None = None,
        command: str | None = None,
        git_rev: str | None = None,
        git_dirty: bool | None = None,
        device: str = "cpu",
        unique: bool = False,
        note: str | None = None,
        tags: Mapping[str, str] | None = None,
    ) -> int:
        """Insert a run with status 'created' (owned by this process: pid, host); return its id.

        ``name`` must follow the name rules (non-empty, no leading/trailing whitespace or control
        characters, at most 200 characters, not all digits). A taken name raises StoreError, unless
        ``unique``: then ``name`` is a base and the run gets the first free of ``name``, ``name-2``, ...,
        chosen and inserted in one transaction (retried if another process takes it meanwhile), so
        concurrent creators never collide. Read the name back with ``get_run(id)["name"]``. ``note`` and
        ``tags`` (:func:`check_note`, :func:`check_tag`) are written in the same transaction."""
        if kind not in m.RUN_KINDS:
            raise StoreError(f"unknown run kind '{kind}'; expected one of {', '.join(m.RUN_KINDS)}")
        check_name(name)
        check_note(note)
        tags = {k: v for k, v in (check_tag(k, v) for k, v in (tags or {}).items())}
        values = dict(
            kind=kind,
            name=name,
            status="created",
            method=method,
            env=str(env),
            seed=int(seed),
            teacher_run_id=None if teacher_run_id is None else int(teacher_run_id),
            recipe_text=recipe_text,
            recipe_hash=recipe_hash,
            recipe_path=None if recipe_path is None else str(recipe_path),
            command=command,
            git_rev=git_rev,
            git_dirty=git_dirty,
            note=note,
            total_steps=int(total_steps),
            current_step=0,
            device=str(device),
            **owner(),
        )
        attempts = 50 if unique else 1
        for attempt in range(attempts):
            try:
                return self._insert_run(values, name, unique, tags)
            except _NameTaken as taken:
                if attempt + 1 >= attempts:
                    raise StoreError(
                        f"a run named '{taken.name}' already exists; choose another name, e.g. '{taken.suggestion}'"
                        if not unique else
                        f"cannot create run '{name}': another process took every free name {attempts} times "
                        f"in a row; try again"
                    ) from None
                time.sleep(random.uniform(0.005, 0.05) * (1 + attempt % 5))
        raise AssertionError("unreachable")

    def _insert_run(self, values: dict[str, Any], name: str, unique: bool, tags: Mapping[str, str] | None = None) -> int:
        with self._write(f"create run '{name}'") as conn:
            chosen = name
            taken = conn.execute(sa.select(m.runs.c.id).where(m.runs.c.name == name)).first()
            if taken is not None:
                suggestion = self._unique_name(conn, name)
                if not unique:
                    raise StoreError(
                        f"a run named '{name}' already exists (id {taken[0]}); choose another name, "
                        f"e.g. '{suggestion}'"
                    )
                chosen = check_name(suggestion)
            teacher = values["teacher_run_id"]
            if teacher is not None:
                self._require_run(conn, int(teacher), f"create run '{name}' (teacher run)")
            try:
                # a savepoint: on PostgreSQL a failed INSERT would otherwise abort the whole transaction
                with conn.begin_nested():
                    result = conn.execute(
                        sa.insert(m.runs).values(**{**values, "name": chosen, "created_at": now()})
                    )
            except sa_exc.IntegrityError as err:
                # another process inserted the same name between our check and our insert (PostgreSQL
                # READ COMMITTED; SQLite's BEGIN IMMEDIATE already serialises creators)
                if _is_unique_violation(err):
                    raise _NameTaken(chosen, self._unique_name(conn, chosen)) from None
                raise
            run_id = int(result.inserted_primary_key[0])
            if tags:
                conn.execute(sa.insert(m.run_tags), [{"run_id": run_id, "key": k, "value": v} for k, v in tags.items()])
            return run_id

    @staticmethod
    def _unique_name(conn: Connection, base: str) -> str:
        names = m.runs.c.name
        taken = set(
            conn.execute(
                sa.select(names).where(sa.or_(names == base, names.startswith(base + "-", autoescape=True)))
            ).scalars()
        )
        if base not in taken:
            return base
        k = 2
        while f"{base}-{k}" in taken:
            k += 1
        return f"{base}-{k}"

    def unique_name(self, base: str) -> str:
        """``base`` if no run has that name, else the first free of ``base-2``, ``base-3``, ..."""
        with self._read() as conn:
            return self._unique_name(conn, base)

    def set_status(self, run_id: int, status: str, *, error: str | None = None) -> None:
        """Set a run's status. 'running' stamps started_at (and clears finished_at and error, so a
        resumed run reads as running); finished/failed/interrupted stamp finished_at."""
        if status not in m.RUN_STATUSES:
            raise StoreError(f"unknown run status '{status}'; expected one of {', '.join(m.RUN_STATUSES)}")
        at = now()
        values: dict[str, Any] = {"status": status}
        if status == "running":
            values.update(started_at=at, finished_at=None, error=None, heartbeat_at=at, **owner())
        elif status in m.TERMINAL_STATUSES:
            values.update(finished_at=at, heartbeat_at=at)
        if error is not None:
            values["error"] = str(error)
        with self._write(f"set status of run {run_id}") as conn:
            result = conn.execute(sa.update(m.runs).where(m.runs.c.id == int(run_id)).values(**values))
            if result.rowcount == 0:
                raise StoreError(f"cannot set status: no run with id {run_id}; see `ebtl list runs`")

    def try_set_status(self, run_id: int, status: str, *, error: str | None = None) -> bool:
        """:meth:`set_status` that never raises: returns False when it could not be written (disk full,
        server stopped, database locked past the busy timeout, ...), with the reason in
        ``self.last_error``. For failure handlers: report the original error first; a run left
        'running' this way reads as 'stale' once its heartbeat is old."""
        try:
            self.set_status(run_id, status, error=error)
        except Exception as err:  # noqa: BLE001 - by contract, nothing escapes
            self.last_error = one_line(str(err)) or type(err).__name__
            return False
        self.last_error = None
        return True

    _UPDATABLE = frozenset(
        {"method", "env", "recipe_path", "command", "git_rev", "total_steps", "current_step", "device", "error",
         "quantile", "tau", "recipe_text"}
    )  # recipe_text: only with an execution key changed (train.stop_at on continuing): the hash stays

    def update_run(self, run_id: int, **fields: Any) -> None:
        """Change descriptive fields of a run (e.g. command, git_rev, device, total_steps on resume)."""
        bad = sorted(set(fields) - self._UPDATABLE)
        if bad:
            raise StoreError(
                f"cannot update run field(s) {', '.join(bad)}; updatable: {', '.join(sorted(self._UPDATABLE))}"
            )
        if not fields:
            return
        for key in ("quantile", "tau"):  # floats; tau may be -inf (q = -1); NaN / None -> NULL
            if key in fields and fields[key] is not None:
                value = float(fields[key])
                fields[key] = None if math.isnan(value) else value
        with self._write(f"update run {run_id}") as conn:
            result = conn.execute(sa.update(m.runs).where(m.runs.c.id == int(run_id)).values(**fields))
            if result.rowcount == 0:
                raise StoreError(f"cannot update run: no run with id {run_id}; see `ebtl list runs`")

    def delete_run(self, ref: int | str, *, force: bool = False) -> int:
        """Delete a run and all its rows; returns its id. Refuses a teacher that transfer runs name,
        unless ``force`` (their teacher_run_id then becomes NULL). Files on disk are not touched."""
        run_id = self.resolve_run(ref)
        with self._write(f"delete run {ref}") as conn:
            students = conn.execute(
                sa.select(m.runs.c.name).where(m.runs.c.teacher_run_id == run_id)
            ).scalars().all()
            if students and not force:
                raise StoreError(
                    f"run {ref} is the teacher of {len(students)} run(s) ({', '.join(students[:3])}"
                    f"{', ...' if len(students) > 3 else ''}); delete those first or pass force"
                )
            conn.execute(sa.update(m.runs).where(m.runs.c.teacher_run_id == run_id).values(teacher_run_id=None))
            for table in (m.step_blocks, m.episodes, m.evaluations, m.metrics, m.checkpoints, m.energy_scores,
                          m.ood_scores, m.run_segments, m.run_tags):
                conn.execute(sa.delete(table).where(table.c.run_id == run_id))
            conn.execute(sa.delete(m.runs).where(m.runs.c.id == run_id))
        return run_id

    # -- tags and notes (metadata: never part of a run's identity) -----------------------------------

    def set_tags(self, ref: int | str, tags: Mapping[str, str]) -> dict[str, str]:
        """Set tags of run ``ref`` (id or name): each key gets its value, replacing the one it had; the
        run's other tags stay. Returns the run's tags after the change (:meth:`update_tags`)."""
        return self.update_tags(ref, set=tags)

    def remove_tags(self, ref: int | str, keys: Sequence[str]) -> dict[str, str]:
        """Remove tags ``keys`` of run ``ref``; a key the run has no tag of is refused (one line naming
        the closest keys it has) and nothing is removed. Returns the run's tags after the change."""
        return self.update_tags(ref, remove=keys)

    def update_tags(self, ref: int | str, set: Mapping[str, str] | None = None,
                    remove: Sequence[str] | None = None) -> dict[str, str]:
        """Remove the tags ``remove`` of run ``ref``, then set ``set`` ({key: value}), in one
        transaction: every key and value is checked (:func:`check_tag`) and every key to remove must be
        one the run has (else StoreError, did you mean, and nothing changes). Returns the run's tags."""
        from ebtl_core.errors import did_you_mean
        checked = dict(check_tag(k, v) for k, v in dict(set or {}).items())
        keys = [check_tag(k)[0] for k in ([remove] if isinstance(remove, str) else list(remove or []))]
        both = sorted(k for k in keys if k in checked)
        if both:
            raise StoreError(f"tag '{both[0]}' is both set and removed; do one")
        run_id = self.resolve_run(ref)
        t = m.run_tags
        with self._write(f"tag run {ref}") as conn:
            self._require_run(conn, run_id, "tag run")
            if keys:
                have = {str(k) for k in conn.execute(sa.select(t.c.key).where(t.c.run_id == run_id)).scalars()}
                missing = [k for k in keys if k not in have]
                if missing:
                    has = f"its tags: {', '.join(sorted(have))}" if have else "it has no tags"
                    raise StoreError(f"run {ref} has no tag '{missing[0]}'{did_you_mean(missing[0], sorted(have))}; {has}")
            gone = sorted({*keys, *checked})
            if gone:
                conn.execute(sa.delete(t).where(t.c.run_id == run_id, t.c.key.in_(gone)))
            if checked:
                conn.execute(sa.insert(t), [{"run_id": run_id, "key": k, "value": v} for k, v in checked.items()])
        return self.tags(run_id)

    def tags(self, ref: int | str) -> dict[str, str]:
        """Run ``ref``'s tags, by key (sorted); {} when it has none."""
        run_id = ref if isinstance(ref, int) and not isinstance(ref, bool) else self.resolve_run(ref)
        return self.tags_of([run_id]).get(int(run_id), {})

    def tags_of(self, run_ids: Sequence[int] | None = None) -> dict[int, dict[str, str]]:
        """The tags of ``run_ids`` (None: every run) in one query: {run id: {key: value}} (runs without
        tags left out; keys sorted)."""
        if "run_tags" in self._absent_tables:
            return {}
        t = m.run_tags
        stmt = sa.select(t.c.run_id, t.c.key, t.c.value).order_by(t.c.run_id, t.c.key)
        ids = None if run_ids is None else sorted({int(i) for i in run_ids})
        if ids is not None and len(ids) <= 500:
            stmt = stmt.where(t.c.run_id.in_(ids))
        out: dict[int, dict[str, str]] = {}
        with self._read() as conn:
            for run_id, key, value in conn.execute(stmt):
                out.setdefault(int(run_id), {})[key] = value
        if ids is not None and len(ids) > 500:
            wanted = set(ids)
            out = {k: v for k, v in out.items() if k in wanted}
        return out

    def set_note(self, ref: int | str, note: str | None) -> None:
        """Set (replace) run ``ref``'s note, or clear it with None (:func:`check_note`)."""
        check_note(note)
        run_id = self.resolve_run(ref)
        with self._write(f"set the note of run {ref}") as conn:
            conn.execute(sa.update(m.runs).where(m.runs.c.id == run_id).values(note=note))

    # -- per-run records ---------------------------------------------------------------------------
