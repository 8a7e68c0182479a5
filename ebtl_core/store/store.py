"""The results database: one :class:`Store` over one SQLAlchemy engine.

Every write method is exactly one transaction, so a process killed mid-call leaves either the whole
batch or nothing. On SQLite (the default) every connection gets WAL journaling, a 30 s busy timeout and
foreign keys (``engine.py``), writes take the write lock up front (``BEGIN IMMEDIATE``) so concurrent
writers queue instead of failing, and bulk rows go straight to the driver's ``executemany`` (see
docs/database.md for measurements). Any other SQLAlchemy URL (PostgreSQL when many machines write) uses
portable Core statements.

This module holds opening (connect, migrate or read an older schema as far as it goes), the
transactions every method uses, the database's id and its files; the methods are grouped in rooms of
their own, each a part of the class: ``lifecycle.py`` (create, status, update, delete, tags, notes),
``records.py`` (a run's rows: steps, episodes, evaluations, metrics, checkpoints, scores),
``queries.py`` (runs and frames out) and ``liveness.py`` (heartbeats, stale, claims).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy import exc as sa_exc
from sqlalchemy.engine import Connection, Engine, make_url

from . import models as m
from .convert import from_json, to_json
from .engine import make_engine
from .errors import FIX_HINT, StoreError, reason
from .lifecycle import Lifecycle
from .liveness import Liveness
from .migrate import migrate, schema_gaps
from .queries import Queries
from .records import Records
from .urls import artifacts_base_dir, resolve_db_url, sha256_file, shown_url, sqlite_file, sqlite_path


def _is_other_file(recorded: Mapping[str, Any], here: Mapping[str, Any], conn: Connection) -> bool:
    """Whether ``recorded`` (the file, or PostgreSQL database, a database id was minted for) still
    exists, unchanged, as another one than ``here``: then the database at ``here`` is a copy of it."""
    if "oid" in here:  # PostgreSQL: a database of this server with the recorded name and oid
        if recorded.get("oid") == here["oid"]:
            return False   # the same database (perhaps renamed: its oid stays)
        still = conn.execute(sa.text("SELECT oid FROM pg_database WHERE datname = :name"),
                             {"name": recorded.get("database")}).scalar_one_or_none()
        return still is not None and int(still) == recorded.get("oid")
    if (recorded.get("device"), recorded.get("inode")) == (here["device"], here["inode"]):
        return False
    try:
        st = os.stat(str(recorded.get("path")))
    except (OSError, ValueError):
        return False   # the original is gone: this file was moved (or restored), not copied
    return (int(st.st_dev), int(st.st_ino)) == (recorded.get("device"), recorded.get("inode"))


class Store(Lifecycle, Records, Queries, Liveness):
    """The results database. Open with :meth:`Store.open`; use as a context manager or call close()."""

    def __init__(self, engine: Engine, url: str, *, readonly: bool = False):
        self.engine = engine
        self.url = url
        self.display_url = shown_url(url)
        self.readonly = readonly
        #: For a read-only open of a database at an older schema: one line saying so (else None).
        self.schema_note: str | None = None
        # columns / tables of the models this database lacks (only a read-only open of an older schema)
        self._absent_columns: dict[str, frozenset[str]] = {}
        self._absent_tables: frozenset[str] = frozenset()
        #: Why the last try_set_status returned False (one line), else None.
        self.last_error: str | None = None
        self.is_sqlite = engine.dialect.name == "sqlite"
        # pysqlite takes '?' placeholders: its executemany is the fast path for the steps table.
        self._raw_executemany = self.is_sqlite and engine.dialect.paramstyle == "qmark"
        # psycopg 3 on PostgreSQL: COPY is several times faster than multi-row INSERTs.
        self._pg_copy = engine.dialect.name == "postgresql" and engine.dialect.driver == "psycopg"
        self._database_id: str | None = None

    # -- lifecycle ---------------------------------------------------------------------------------

    @classmethod
    def open(cls, url: str | None = None, *, readonly: bool = False) -> "Store":
        """Resolve ``url`` (see :func:`resolve_db_url`), connect, and bring the schema to head.

        ``readonly=True`` (listing and report commands): never writes and never migrates. A SQLite file
        must exist ("no database at PATH; ..." otherwise) and is opened read-only without touching its
        journal mode, so a read-only directory can be read. A database at an older schema is read as
        far as it goes (what it lacks reads as NULL / empty; ``store.schema_note`` says so); a newer
        one is refused."""
        resolved = resolve_db_url(url)
        engine = make_engine(resolved, readonly=readonly)
        shown = shown_url(resolved)
        store = cls(engine, resolved, readonly=readonly)
        try:
            if readonly:
                store._check_schema_readonly(shown)
            else:
                migrate(engine, shown)
                store._check_file_identity()
        except StoreError:
            engine.dispose()
            raise
        except Exception as err:  # noqa: BLE001 - every way of failing to open is a StoreError
            engine.dispose()
            raise StoreError(f"cannot open database '{shown}': {reason(err)}; {FIX_HINT}") from None
        return store


    def _check_schema_readonly(self, shown: str) -> None:
        gaps = schema_gaps(self.engine, shown)
        if gaps is not None:
            self._absent_tables, self._absent_columns, self.schema_note = gaps

    def _columns(self, table: sa.Table) -> list:
        """Select-list for all of ``table``'s columns; on an older schema a missing column reads as NULL."""
        absent = self._absent_columns.get(table.name)
        if not absent:
            return list(table.columns)
        return [sa.null().label(c.name) if c.name in absent else c for c in table.columns]

    def close(self) -> None:
        self.engine.dispose()

    def __enter__(self) -> "Store":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Store({self.display_url!r})"

    @property
    def artifacts_dir(self) -> Path:
        """This database's own directory for checkpoints and other run files:
        ``<artifacts_base_dir(url)>/<database_id>/`` (base: env EBTL_ARTIFACTS, else ebtl-artifacts/ next
        to the SQLite file, else ./ebtl-artifacts). Not created here."""
        db_id = self.database_id
        if db_id is None:
            raise StoreError(
                f"database '{self.display_url}' has no id yet (schema older than 0002); any writing "
                f"command (train, transfer, resume) migrates it"
            )
        return artifacts_base_dir(self.url) / db_id

    def run_dir(self, run_id: int) -> Path:
        """The directory for one run's files: ``artifacts_dir / f"run-{run_id}"`` (not created here)."""
        return self.artifacts_dir / f"run-{int(run_id)}"

    def verify_checkpoint(self, row: Mapping[str, Any]) -> Path:
        """Check a checkpoint row (a ``latest_checkpoint`` dict or a ``checkpoints()`` frame row): its file
        exists and its bytes match the recorded sha256. Returns the path; raises StoreError (one line)
        otherwise. Call it before every load: it catches a file another database or run overwrote, a
        truncated copy, or a moved artifacts directory."""
        path = Path(str(row["path"]))
        what = f"checkpoint of run {row.get('run_id', '?')} at step {row.get('step', '?')}"
        if not path.is_file():
            raise StoreError(
                f"{what} is missing: no file {path} (moved or deleted? artifacts of this database live "
                f"under {artifacts_base_dir(self.url)})"
            )
        try:
            digest = sha256_file(path)
        except OSError as err:
            raise StoreError(f"{what} cannot be read: {path}: {err.strerror or err}") from None
        if digest != str(row["sha256"]):
            raise StoreError(
                f"{what} does not match its recorded sha256: {path} was changed or damaged after it "
                f"was written (recorded {str(row['sha256'])[:12]}..., file {digest[:12]}...)"
            )
        return path

    @property
    def database_id(self) -> str | None:
        """This database's UUID (made by migration 0002; None only for a read-only open of an older
        schema, which has none yet)."""
        if self._database_id is None:
            if "meta" in self._absent_tables:
                return None
            t = m.meta
            with self._read() as conn:
                self._database_id = conn.execute(
                    sa.select(t.c.value).where(t.c.key == "database_id")
                ).scalar_one_or_none()
        return self._database_id

    # -- the file the database id belongs to ---------------------------------------------------------

    #: meta key of the SQLite file the database id was minted for (or last seen in): path, device, inode
    FILE_KEY = "database_file"

    def _file_identity(self) -> dict[str, Any] | None:
        """This database's identity: a SQLite file's (path, device, inode); a PostgreSQL database's
        (name, oid: ``CREATE DATABASE ... TEMPLATE`` makes a new oid, a rename keeps it; ``path`` is
        how messages name it); None for other databases."""
        if self.engine.dialect.name == "postgresql":
            with self._read() as conn:
                name, oid = conn.execute(sa.text(
                    "SELECT current_database(), oid FROM pg_database WHERE datname = current_database()")).one()
            return {"path": f"PostgreSQL database {name!r}", "database": str(name), "oid": int(oid)}
        path = sqlite_path(self.url)
        if path is None or not path.exists():
            return None
        st = path.stat()
        return {"path": str(path), "device": int(st.st_dev), "inode": int(st.st_ino)}

    def _check_file_identity(self) -> None:
        """On a writing open of a SQLite file: is this file the one its database id was minted for?

        A database copied with ``cp`` (or restored beside its original) keeps the original's
        ``database_id``, so both would keep their checkpoints in one ``<base>/<id>/`` folder and
        overwrite each other's. The id's file (path, device, inode) is recorded in ``meta``; when this
        file is another one and the recorded file still exists as it was, this database is a copy: it
        is re-keyed (:meth:`_rekey`: a new id, its own artifact folder, the checkpoint files it
        references linked or copied there), with one warning. A file that was moved or restored over
        its original (the recorded file gone or replaced) keeps its id; the record follows the file."""
        here = self._file_identity()
        if here is None or self.database_id is None:
            return
        t = m.meta
        with self._read() as conn:
            text = conn.execute(sa.select(t.c.value).where(t.c.key == self.FILE_KEY)).scalar_one_or_none()
        recorded = from_json(text) if text else None
        if isinstance(recorded, dict) and all(recorded.get(k) == v for k, v in here.items()):
            return   # the common case: one small query
        with self._write("record the database's file") as conn:
            text = conn.execute(sa.select(t.c.value).where(t.c.key == self.FILE_KEY)).scalar_one_or_none()
            recorded = from_json(text) if text else None
            if isinstance(recorded, dict) and _is_other_file(recorded, here, conn):
                self._rekey(conn, recorded, here)
            stored = {"key": self.FILE_KEY, "value": to_json(here)}
            if text is None:
                conn.execute(t.insert().values(**stored))
            else:
                conn.execute(t.update().where(t.c.key == self.FILE_KEY).values(value=stored["value"]))

    def _rekey(self, conn: Connection, original: dict[str, Any], here: dict[str, Any]) -> None:
        """Give this database (a copy of ``original``) an id of its own, in the caller's transaction.
        Every checkpoint row whose file lies in the old id's folder is pointed at the same relative
        path in the new folder, where the file is hard-linked (or copied, across file systems):
        checkpoint files are only ever replaced by a rename, never written in place, so neither
        database's later writes can change the other's files. Rows whose file is missing keep
        their path (their sha256 still guards every load)."""
        import shutil
        import uuid
        import warnings

        from ebtl_core.errors import EbtlWarning
        old_id = str(self.database_id)
        new_id = str(uuid.uuid4())
        new_dir = artifacts_base_dir(self.url) / new_id
        ck = m.checkpoints
        moved = 0
        for row_id, path_text in conn.execute(sa.select(ck.c.id, ck.c.path)).all():
            path = Path(str(path_text))
            if old_id not in path.parts or not path.is_file():
                continue
            parts = path.parts
            at = len(parts) - 1 - parts[::-1].index(old_id)
            target = new_dir.joinpath(*parts[at + 1:])
            target.parent.mkdir(parents=True, exist_ok=True)
            target.unlink(missing_ok=True)   # a leftover of an attempt that rolled back
            try:
                os.link(path, target)
            except OSError:
                shutil.copy2(path, target)
            conn.execute(ck.update().where(ck.c.id == row_id).values(path=str(target)))
            moved += 1
        conn.execute(m.meta.update().where(m.meta.c.key == "database_id").values(value=new_id))
        self._database_id = new_id
        warnings.warn(
            f"{here['path']} is a copy of {original['path']} (it had that database's id {old_id}); it now has an id "
            f"of its own, {new_id}, and keeps its checkpoints in {new_dir} ({moved} checkpoint file(s) of the original "
            f"linked there), so neither can overwrite the other's", EbtlWarning, stacklevel=2)

    # -- transactions ------------------------------------------------------------------------------

    @contextlib.contextmanager
    def _write(self, what: str) -> Iterator[Connection]:
        """One write transaction (BEGIN IMMEDIATE on SQLite); DB errors become StoreError."""
        if self.readonly:
            raise StoreError(f"cannot {what}: database '{self.display_url}' was opened read-only")
        try:
            with self.engine.connect() as conn:
                conn.execution_options(ebtl_begin="BEGIN IMMEDIATE")
                with conn.begin():
                    yield conn
        except StoreError:
            raise
        except sa_exc.IntegrityError as err:
            raise StoreError(f"cannot {what}: {reason(err)}") from None
        except Exception as err:  # noqa: BLE001 - SQLAlchemy-wrapped and raw driver errors alike
            if isinstance(err, (sa_exc.DBAPIError, *self._dbapi_error_types())):
                raise StoreError(
                    f"database error while trying to {what} in '{self.display_url}': {reason(err)}"
                ) from None
            raise

    @contextlib.contextmanager
    def _read(self) -> Iterator[Connection]:
        try:
            with self.engine.connect() as conn:
                yield conn
        except StoreError:
            raise
        except Exception as err:  # noqa: BLE001
            if isinstance(err, (sa_exc.DBAPIError, *self._dbapi_error_types())):
                raise StoreError(f"database error while reading '{self.display_url}': {reason(err)}") from None
            raise

    @staticmethod
    def _require_run(conn: Connection, run_id: int, what: str) -> None:
        found = conn.execute(sa.select(m.runs.c.id).where(m.runs.c.id == run_id)).first()
        if found is None:
            raise StoreError(f"cannot {what}: no run with id {run_id}; see `ebtl list runs`")

    def _dbapi_error_types(self) -> tuple[type, ...]:
        dbapi = getattr(self.engine.dialect, "dbapi", None) or getattr(self.engine.dialect, "loaded_dbapi", None)
        error = getattr(dbapi, "Error", None)
        return (error,) if isinstance(error, type) else ()


def default_artifacts_dir(db_url: str | None = None, database_id: str | None = None) -> Path:
    """Where the database at ``db_url`` keeps checkpoints and other run files:
    ``artifacts_base_dir(db_url) / database_id``. Without ``database_id`` the database is opened
    read-only to read its UUID (so it must exist; prefer ``store.artifacts_dir`` with an open store)."""
    if database_id is None:
        url = resolve_db_url(db_url)
        try:
            parsed = make_url(url)
        except sa_exc.ArgumentError:
            parsed = None
        if parsed is not None and parsed.get_backend_name() == "sqlite" and sqlite_file(parsed) is None:
            raise StoreError(
                "an in-memory database has no lasting artifacts directory; use store.artifacts_dir of the open store"
            )
        with Store.open(url, readonly=True) as store:
            return store.artifacts_dir
    return artifacts_base_dir(db_url) / str(database_id)
