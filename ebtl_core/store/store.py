"""The results database: connection, migration, writes and queries.

One :class:`Store` wraps one SQLAlchemy engine. Every write method is exactly one transaction, so a
process killed mid-call leaves either the whole batch or nothing. On SQLite (the default) every
connection gets WAL journaling, a 30 s busy timeout and foreign keys (a ``connect`` event), writes take
the write lock up front (``BEGIN IMMEDIATE``) so concurrent writers queue instead of failing, and
``add_steps`` goes straight to the driver's ``executemany`` (see docs/database.md for measurements).
Any other SQLAlchemy URL (PostgreSQL when many machines write) uses portable Core statements.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import fnmatch
import hashlib
import itertools
import json
import math
import os
import random
import re
import socket
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy import exc as sa_exc
from sqlalchemy.engine import URL, Connection, Engine, make_url

import ebtl_core

from . import models as m

if TYPE_CHECKING:  # pandas is imported on first query, to keep `import ebtl_core.store` (and CLI start) light
    import numpy as np
    import pandas as pd
else:

    class _LazyNumpy:
        """``np`` until first used: the first attribute access imports numpy and puts the module itself
        in this module's globals. ``import ebtl_core.store`` and ``ebtl list runs`` (which never
        converts arrays) skip numpy's ~0.13 s import."""

        def __getattr__(self, attr: str):
            import numpy

            globals()["np"] = numpy
            return getattr(numpy, attr)

    np = _LazyNumpy()

#: The Alembic migration environment, shipped inside the package (so a wheel install can open a database).
DB_DIR = Path(__file__).resolve().parent / "migrations"
BUSY_TIMEOUT_S = 30.0
#: Step rows a step block holds once a run's small per-rollout blocks are merged (recipe train.record_flush).
BLOCK_ROWS = 8192
# add_steps' two statements, built once (it runs once per rollout)
_NEAR_BLOCKS = sa.select(m.step_blocks.c.start_step, m.step_blocks.c.stop_step, m.step_blocks.c.rows).where(
    m.step_blocks.c.run_id == sa.bindparam("run"),
    sa.or_(m.step_blocks.c.rows < sa.bindparam("small"),
           sa.and_(m.step_blocks.c.start_step < sa.bindparam("stop"), m.step_blocks.c.stop_step > sa.bindparam("start"))))
_INSERT_BLOCK = m.step_blocks.insert()
DEFAULT_DB_NAME = "ebtl.db"
ARTIFACTS_DIR_NAME = "ebtl-artifacts"
DEFAULT_STALE_S = 120.0
#: Statuses a live process may be in; past the stale threshold without a heartbeat they read as 'stale'.
_LIVE_STATUSES = ("created", "running")
#: The run columns that decide a created/running run's derived status (``stale``).
_LIVENESS_COLUMNS = ("status", "heartbeat_at", "started_at", "created_at", "pid", "host")
_SQLITE_ROWS_PER_INSERT = 64
_FIX_HINT = "check --db / EBTL_DB"


class _NameTaken(Exception):
    """Internal: a run name was taken by a concurrent transaction (retry with a fresh choice)."""

    def __init__(self, name: str, suggestion: str):
        super().__init__(name)
        self.name, self.suggestion = name, suggestion


def _is_unique_violation(err: BaseException) -> bool:
    text = str(getattr(err, "orig", err))
    return "UNIQUE constraint failed" in text or "duplicate key" in text or "uq_runs_name" in text


class StoreError(Exception):
    """A database problem, described in one line that says what is wrong and how to fix it."""

    def __init__(self, message: str):
        super().__init__(_one_line(message))


def _one_line(text: Any) -> str:
    return " ".join(str(text).split())


def _reason(err: BaseException) -> str:
    """The driver's own message (first line) for a SQLAlchemy/DBAPI error, else the error itself."""
    orig = getattr(err, "orig", None)
    text = str(orig if orig is not None else err).strip()
    first = text.splitlines()[0] if text else type(err).__name__
    return _one_line(first) or type(err).__name__


def _now() -> _dt.datetime:
    return _dt.datetime.now(_dt.timezone.utc)


def _owner() -> dict[str, Any]:
    """The columns naming this process as a run's owner."""
    return {"pid": os.getpid(), "host": socket.gethostname()[:255]}


# --------------------------------------------------------------------------------------------------
# URLs and locations


def resolve_db_url(cli_value: str | None = None) -> str:
    """The database URL to use: ``cli_value``, else env ``EBTL_DB``, else ``sqlite:///<cwd>/ebtl.db``.

    A value without ``://`` is a path to a SQLite file (made absolute against the current directory).
    """
    value = cli_value.strip() if isinstance(cli_value, str) and cli_value.strip() else None
    if value is None:
        env = os.environ.get("EBTL_DB", "").strip()
        value = env or None
    if value is None:
        return f"sqlite:///{Path.cwd() / DEFAULT_DB_NAME}"
    if "://" not in value:
        return f"sqlite:///{Path(value).expanduser().absolute()}"
    return value


def _sqlite_file(url: URL) -> Path | None:
    """The file behind a SQLite URL, or None for in-memory databases (and non-SQLite URLs)."""
    if url.get_backend_name() != "sqlite":
        return None
    database = url.database or ""
    if database in ("", ":memory:"):
        return None
    if database.startswith("file:"):  # URI form: sqlite:///file:path?mode=...&uri=true
        if "mode=memory" in database or url.query.get("mode") == "memory":
            return None
        database = database[len("file:") :].split("?", 1)[0]
        if database in ("", ":memory:"):
            return None
    return Path(database).expanduser().absolute()


def artifacts_base_dir(db_url: str | None = None) -> Path:
    """The directory that holds the artifact directories of databases: env ``EBTL_ARTIFACTS``, else
    ``ebtl-artifacts/`` next to the SQLite file, else ``./ebtl-artifacts`` (server databases, in-memory
    SQLite). Each database's own files go in ``<this>/<database UUID>/`` (:func:`default_artifacts_dir`)."""
    env = os.environ.get("EBTL_ARTIFACTS", "").strip()
    if env:
        return Path(env).expanduser().absolute()
    try:
        path = _sqlite_file(make_url(resolve_db_url(db_url)))
    except sa_exc.ArgumentError:
        path = None
    if path is not None:
        return path.parent / ARTIFACTS_DIR_NAME
    return Path.cwd() / ARTIFACTS_DIR_NAME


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
        if parsed is not None and parsed.get_backend_name() == "sqlite" and _sqlite_file(parsed) is None:
            raise StoreError(
                "an in-memory database has no lasting artifacts directory; use store.artifacts_dir of the open store"
            )
        with Store.open(url, readonly=True) as store:
            return store.artifacts_dir
    return artifacts_base_dir(db_url) / str(database_id)


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """The hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            digest.update(block)
    return digest.hexdigest()


def stale_after_s() -> float:
    """Seconds without a heartbeat after which a running (or created) run reads as ``stale``:
    env ``EBTL_STALE_S``, else 120."""
    text = os.environ.get("EBTL_STALE_S", "").strip()
    if not text:
        return DEFAULT_STALE_S
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value > 0 and math.isfinite(value)):
        raise StoreError(f"EBTL_STALE_S={text!r} is not a positive number of seconds (default {DEFAULT_STALE_S:g})")
    return value


def _pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists on this machine (a zombie counts as dead)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return True
    try:  # Linux: a killed child not yet reaped by its parent is a zombie, as dead as it gets
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except (OSError, IndexError):
        return True


#: Unicode's bidirectional controls (embeddings, overrides, isolates, marks): a name holding one can
#: display as another name (U+202E reverses what follows)
_BIDI_CONTROLS = frozenset("\u061c\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")
#: the largest id a run can have (SQLite's and PostgreSQL's 64-bit integers)
_MAX_ID = (1 << 63) - 1


def _check_name(name: Any) -> str:
    """A run name, checked against the name rules (docs/database.md); returns it unchanged."""
    if not isinstance(name, str) or not name.strip():
        raise StoreError("a run needs a non-empty name")
    if name != name.strip():
        raise StoreError(f"run name {name!r} starts or ends with whitespace; remove it")
    if len(name) > m.NAME_MAX_LENGTH:
        raise StoreError(
            f"run name '{name[:40]}...' is {len(name)} characters long; the limit is {m.NAME_MAX_LENGTH}"
        )
    if any(ord(c) < 32 or 127 <= ord(c) < 160 for c in name):
        raise StoreError(f"run name {name!r} contains control characters (newline, tab, ...); remove them")
    bidi = [c for c in name if c in _BIDI_CONTROLS]
    if bidi:
        raise StoreError(f"run name {name.encode('ascii', 'backslashreplace').decode()!r} contains a bidirectional "
                         f"text control (U+{ord(bidi[0]):04X}), which makes a name display as another; remove it")
    if name.isdigit():
        raise StoreError(f"run name '{name}' is all digits, which would read as a run id; add a letter")
    return name


def _control_chars(text: str, allowed: str = "") -> bool:
    return any((ord(c) < 32 or ord(c) == 127) and c not in allowed for c in text)


def check_tag(key: Any, value: Any = None) -> tuple[str, str | None]:
    """A tag's key (and value, unless None), checked against the tag rules; returns them unchanged.

    A key is 1-64 characters with no control characters, no leading/trailing whitespace, and no ``=``
    (``key=value`` on the command line) or ``,`` (``--columns tag:KEY,...``); a value is 1-256
    characters with no control characters and no leading/trailing whitespace. Tags are metadata: they
    are not part of a run's identity (its resolved recipe)."""
    if not isinstance(key, str) or not key.strip():
        raise StoreError("a tag needs a non-empty key, as in key=value")
    if key != key.strip():
        raise StoreError(f"tag key {key!r} starts or ends with whitespace; remove it")
    if len(key) > m.TAG_KEY_MAX_LENGTH:
        raise StoreError(f"tag key '{key[:20]}...' is {len(key)} characters long; the limit is {m.TAG_KEY_MAX_LENGTH}")
    if _control_chars(key):
        raise StoreError(f"tag key {key!r} contains control characters (newline, tab, ...); remove them")
    if "=" in key or "," in key:
        raise StoreError(f"tag key {key!r} contains '{'=' if '=' in key else ','}', which a tag key may not hold")
    if value is None:
        return key, None
    if not isinstance(value, str) or not value.strip():
        raise StoreError(f"tag '{key}' needs a non-empty value, as in {key}=value (remove a tag with --remove {key})")
    if value != value.strip():
        raise StoreError(f"the value of tag '{key}' ({value!r}) starts or ends with whitespace; remove it")
    if len(value) > m.TAG_VALUE_MAX_LENGTH:
        raise StoreError(f"the value of tag '{key}' is {len(value)} characters long; the limit is {m.TAG_VALUE_MAX_LENGTH}")
    if _control_chars(value):
        raise StoreError(f"the value of tag '{key}' ({value!r}) contains control characters (newline, tab, ...); remove them")
    return key, value


def parse_tag(text: str, *, bare: bool = False) -> tuple[str, str | None]:
    """``key=value`` (the first ``=`` splits) as a checked (key, value); with ``bare``, a lone ``key``
    is (key, None): a filter for the key with any value."""
    text = str(text)
    if "=" not in text:
        if bare:
            return check_tag(text)
        raise StoreError(f"tag {text!r} is not key=value")
    key, value = text.split("=", 1)
    return check_tag(key, value)


def check_note(note: Any) -> str | None:
    """A run's note, checked: None (no note), or 1-4000 characters of text (newlines and tabs allowed,
    other control characters not) that are not all whitespace. Returns it unchanged."""
    if note is None:
        return None
    if not isinstance(note, str) or not note.strip():
        raise StoreError("a note needs some text (an empty note is none: clear it instead)")
    if len(note) > m.NOTE_MAX_LENGTH:
        raise StoreError(f"the note is {len(note)} characters long; the limit is {m.NOTE_MAX_LENGTH}")
    if _control_chars(note, allowed="\n\t"):
        raise StoreError("the note contains control characters other than newlines and tabs; remove them")
    return note


def _is_other_file(recorded: Mapping[str, Any], here: Mapping[str, Any]) -> bool:
    """Whether ``recorded`` (the file a database id was minted for) still exists, unchanged, as a file
    other than ``here``: then the database at ``here`` is a copy of it."""
    if (recorded.get("device"), recorded.get("inode")) == (here["device"], here["inode"]):
        return False
    try:
        st = os.stat(str(recorded.get("path")))
    except (OSError, ValueError):
        return False   # the original is gone: this file was moved (or restored), not copied
    return (int(st.st_dev), int(st.st_ino)) == (recorded.get("device"), recorded.get("inode"))


def _shown(url: str) -> str:
    """``url`` for messages: as given, with any password masked."""
    try:
        parsed = make_url(url)
    except Exception:  # noqa: BLE001 - only for display
        return str(url)
    return str(url) if parsed.password is None else parsed.render_as_string(hide_password=True)


# --------------------------------------------------------------------------------------------------
# Engine


def _install_sqlite_hooks(engine: Engine, readonly: bool = False) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn, _record):  # pragma: no cover - exercised through every connection
        # SQLAlchemy, not pysqlite, decides where transactions begin (see _on_begin): pysqlite's
        # legacy mode would run SELECT and DDL outside any transaction.
        dbapi_conn.isolation_level = None
        cur = dbapi_conn.cursor()
        try:
            cur.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
            if readonly:  # the journal mode is the file's (WAL, set by writers); change nothing
                cur.execute("PRAGMA query_only = ON")
                return
            cur.execute("PRAGMA foreign_keys = ON")
            _set_wal(cur)
            # WAL + NORMAL: a commit is atomic and survives a killed process; only an OS crash or power
            # loss can lose the last few commits (never corrupting the file).
            cur.execute("PRAGMA synchronous = NORMAL")
        finally:
            cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn):  # pragma: no cover - exercised through every transaction
        conn.exec_driver_sql(conn.get_execution_options().get("ebtl_begin", "BEGIN"))


def _set_wal(cur) -> None:
    """Put the file in WAL mode (persistent: after the first open there is nothing to do).

    SQLite does not run the busy handler for the conversion itself, so two processes opening a fresh
    file at once could fail with "database is locked" at once; the conversion is retried with backoff
    within the busy timeout, and another process converting meanwhile counts as done."""
    import sqlite3

    deadline = time.monotonic() + BUSY_TIMEOUT_S
    delay = 0.002
    while True:
        try:
            if cur.execute("PRAGMA journal_mode").fetchone()[0].lower() != "wal":
                cur.execute("PRAGMA journal_mode = WAL")  # ':memory:' answers 'memory': nothing to convert
            return
        except sqlite3.OperationalError as err:
            if "locked" not in str(err) or time.monotonic() + delay > deadline:
                raise
        time.sleep(delay * (1 + random.random()))
        delay = min(delay * 2, 0.1)


def _sqlite_readonly_connect(path: Path):
    """A connector that opens ``path`` read-only and creates no file.

    ``mode=ro`` when a ``-wal`` file exists (a writer has the database open, or a crashed one left
    commits there): SQLite then reads through the existing WAL index. Without one, the whole database is
    in the main file, and ``mode=ro`` would create ``-wal``/``-shm`` files beside it (which fails in a
    read-only directory): ``immutable=1`` reads the main file alone, with no locks and no new files.
    """
    import sqlite3
    from urllib.parse import quote

    target = "file:" + quote(str(path))

    def connect():
        wal = path.with_name(path.name + "-wal")
        flags = "mode=ro" if wal.exists() else "mode=ro&immutable=1"
        return sqlite3.connect(f"{target}?{flags}", uri=True, timeout=BUSY_TIMEOUT_S, check_same_thread=False)

    return connect


def _check_writable(path: Path, shown: str) -> None:
    """A SQLite file a writing command opens: it and its directory (where SQLite keeps the -wal and
    -shm files) must be writable, else one line saying the database is read-only (SQLite itself would
    say "unable to open database file")."""
    if path.exists() and not os.access(path, os.W_OK):
        raise StoreError(f"database '{shown}' is read-only (no write permission on {path}); writing commands (train, "
                         f"transfer, resume, study run) need it writable; list, show and report commands read it as it is")
    if not os.access(path.parent, os.W_OK):
        what = "is read-only" if path.exists() else "cannot be created"
        raise StoreError(f"database '{shown}' {what}: its directory {path.parent} is not writable (SQLite keeps its "
                         f"-wal and -shm files beside the database); make it writable, or use a copy elsewhere; list, "
                         f"show and report commands read it as it is")


def make_engine(url: str, *, readonly: bool = False) -> Engine:
    """A SQLAlchemy engine for ``url`` with ebtl's connection settings; raises :class:`StoreError`.

    ``readonly``: never writes (SQLite: a read-only URI connection that creates no files and leaves the
    journal mode alone; PostgreSQL: read-only sessions). A SQLite file must then exist already."""
    try:
        parsed = make_url(url)
    except sa_exc.ArgumentError:
        raise StoreError(
            f"cannot open database '{url}': not a database URL (expected e.g. sqlite:///path/ebtl.db, "
            f"postgresql://user@host/dbname, or a bare file path); {_FIX_HINT}"
        ) from None
    shown = _shown(url)
    backend = parsed.get_backend_name()
    kwargs: dict[str, Any] = {}
    if backend == "sqlite":
        path = _sqlite_file(parsed)
        if path is not None:
            if not path.parent.is_dir():
                raise StoreError(
                    f"cannot open database '{shown}': directory '{path.parent}' does not exist; "
                    f"create it or point --db / EBTL_DB elsewhere"
                )
            if path.is_dir():
                raise StoreError(
                    f"cannot open database '{shown}': '{path}' is a directory, not a database file; "
                    f"{_FIX_HINT}"
                )
            if readonly and not path.exists():
                raise StoreError(f"no database at {path}; train a run first or pass --db")
            if not readonly:
                _check_writable(path, shown)
        elif readonly:
            raise StoreError(f"cannot open database '{shown}' read-only: an in-memory database is always empty; {_FIX_HINT}")
        kwargs["connect_args"] = {"timeout": BUSY_TIMEOUT_S}
        if readonly:
            # NullPool: each read gets a fresh connection, which re-decides mode=ro vs immutable=1 (a
            # writer that started meanwhile has made a -wal file whose commits must be seen)
            kwargs = {"creator": _sqlite_readonly_connect(path), "poolclass": sa.pool.NullPool}
    else:
        kwargs["pool_pre_ping"] = True
        if backend == "postgresql" and parsed.get_driver_name() in ("psycopg", "psycopg2") and "connect_timeout" not in parsed.query:
            kwargs["connect_args"] = {"connect_timeout": 10}  # libpq waits forever by default
    try:
        engine = sa.create_engine(parsed, **kwargs)
    except sa_exc.NoSuchModuleError:
        raise StoreError(
            f"cannot open database '{shown}': unknown database type '{parsed.drivername}' "
            f"(e.g. sqlite, postgresql, postgresql+psycopg); {_FIX_HINT}"
        ) from None
    except ImportError as err:
        hint = "pip install 'psycopg[binary]' and use postgresql+psycopg://" if backend == "postgresql" else ""
        raise StoreError(
            f"cannot open database '{shown}': its driver is not installed ({_reason(err)}); "
            f"{hint + ', or ' if hint else 'install it or '}{_FIX_HINT}"
        ) from None
    except Exception as err:  # noqa: BLE001 - bad arguments in the URL and the like
        raise StoreError(f"cannot open database '{shown}': {_reason(err)}; {_FIX_HINT}") from None
    if backend == "sqlite":
        _install_sqlite_hooks(engine, readonly)
    elif readonly and backend == "postgresql":

        @event.listens_for(engine, "connect")
        def _read_only_session(dbapi_conn, _record):  # pragma: no cover - every connection
            cur = dbapi_conn.cursor()
            try:
                cur.execute("SET SESSION CHARACTERISTICS AS TRANSACTION READ ONLY")
            finally:
                cur.close()
            dbapi_conn.commit()

    return engine


# --------------------------------------------------------------------------------------------------
# Migrations


def alembic_config(connection: Connection | None = None):
    """An Alembic ``Config`` for the repo's ``db/`` folder (optionally carrying an open connection)."""
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(DB_DIR).replace("%", "%%"))
    cfg.set_main_option("path_separator", "os")
    if connection is not None:
        cfg.attributes["connection"] = connection
    return cfg


_SCRIPT_INFO: tuple[str, frozenset[str]] | None = None
_REVISION_LINE = re.compile(r"^(revision|down_revision)\s*(?::[^=]*)?=\s*(.+?)\s*$", re.MULTILINE)


def _parse_versions(versions: Path) -> tuple[str, frozenset[str]] | None:
    """(head, all revisions) read from the ``revision`` / ``down_revision`` lines of the migration
    files, without importing alembic (whose import alone costs a read-only command ~0.2 s). None when
    the files do not give one linear history with a single head (alembic then decides)."""
    import ast

    revisions: dict[str, tuple[str, ...]] = {}
    for path in sorted(versions.glob("*.py")):
        found = dict((key, value) for key, value in _REVISION_LINE.findall(path.read_text(encoding="utf-8")))
        if "revision" not in found:
            continue
        try:
            rev = ast.literal_eval(found["revision"])
            down = ast.literal_eval(found.get("down_revision", "None"))
        except (ValueError, SyntaxError):
            return None
        if not isinstance(rev, str) or rev in revisions:
            return None
        downs = () if down is None else (down,) if isinstance(down, str) else tuple(down)
        if not all(isinstance(d, str) for d in downs):
            return None
        revisions[rev] = downs
    parents = {d for downs in revisions.values() for d in downs}
    heads = [rev for rev in revisions if rev not in parents]
    if len(heads) != 1 or not parents <= set(revisions):
        return None
    return heads[0], frozenset(revisions)


def _script_info() -> tuple[str, frozenset[str]]:
    """(head revision, all known revisions) of migrations/versions; read once per process."""
    global _SCRIPT_INFO
    if _SCRIPT_INFO is None:
        info = _parse_versions(DB_DIR / "versions")
        if info is None:  # branches, merges or unusual files: ask alembic itself
            from alembic.script import ScriptDirectory

            script = ScriptDirectory.from_config(alembic_config())
            info = (script.get_current_head(), frozenset(rev.revision for rev in script.walk_revisions()))
        _SCRIPT_INFO = info
    return _SCRIPT_INFO


#: The revision that took the recipe's name out of run identity (a data migration of runs.recipe_hash).
IDENTITY_REVISION = "0004"

#: Alembic's bookkeeping table (migrations/env.py keeps alembic's default name and schema).
_VERSION_TABLE = sa.table("alembic_version", sa.column("version_num", sa.String(32)))


def _current_revisions(conn: Connection) -> set[str]:
    """The revisions the database is at (empty for a database alembic never touched): a plain query of
    ``alembic_version``, as alembic's ``MigrationContext.get_current_heads`` makes, without importing
    alembic."""
    if not sa.inspect(conn).has_table(_VERSION_TABLE.name):
        return set()
    return {str(v) for v in conn.execute(sa.select(_VERSION_TABLE.c.version_num)).scalars() if v is not None}


def _migrate(engine: Engine, shown: str) -> None:
    head, known = _script_info()
    with engine.connect() as conn:
        current = _current_revisions(conn)
    if current == {head}:
        return  # the common case: one small query
    unknown = current - known
    if unknown:
        raise StoreError(
            f"database '{shown}' is at schema revision {', '.join(sorted(unknown))}, which this ebtl "
            f"does not know (newest known: {head}); upgrade ebtl or use another database ({_FIX_HINT})"
        )
    from alembic import command

    with engine.connect() as conn:
        conn.execution_options(ebtl_begin="BEGIN IMMEDIATE")
        with conn.begin():
            # Re-read under the write lock (SQLite) / advisory lock (PostgreSQL, in env.py): a process
            # that migrated meanwhile leaves nothing to do, and alembic re-checks the same way.
            command.upgrade(alembic_config(conn), "head")


# --------------------------------------------------------------------------------------------------
# Column conversion (numpy -> Python values, cheaply)


def _is_bool(col: sa.Column) -> bool:
    return isinstance(col.type, sa.Boolean)


def _is_int(col: sa.Column) -> bool:
    return isinstance(col.type, sa.Integer)


def _is_float(col: sa.Column) -> bool:
    return isinstance(col.type, sa.Float)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (_dt.datetime, _dt.date)):
        return obj.isoformat()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def _to_json(value: Any) -> str | None:
    if value is None:
        return None
    if isinstance(value, str):
        return value
    return json.dumps(value, default=_json_default, allow_nan=False, sort_keys=True)


def _from_json(text: str | None) -> Any:
    if text is None:
        return None
    try:
        return json.loads(text)
    except (TypeError, ValueError):
        return text


def _nan_to_none(values: list, arr: np.ndarray) -> list:
    nan = np.isnan(arr)
    if nan.any():
        for i in np.flatnonzero(nan).tolist():
            values[i] = None
    return values


def _host_array(value: Any) -> Any:
    """torch tensors (any device) -> numpy; everything else unchanged."""
    if hasattr(value, "detach") and hasattr(value, "cpu"):
        return value.detach().cpu().numpy()
    return value


def _convert(what: str, col: sa.Column, value: Any, n: int) -> list:
    """A column of ``n`` values as a list of Python scalars (None for NULL)."""
    if not (_is_bool(col) or _is_int(col) or _is_float(col)):  # text: JSON-encode non-strings
        seq = list(value) if isinstance(value, (list, tuple)) else np.asarray(value, dtype=object).tolist()
        if len(seq) != n:
            raise StoreError(f"{what}: column '{col.name}' has {len(seq)} values, the others {n}")
        values = [_to_json(v) for v in seq]
        if not col.nullable and any(v is None for v in values):
            raise StoreError(f"{what}: column '{col.name}' has missing values but may not be NULL")
        return values
    arr = np.asarray(value)
    if arr.ndim == 0:
        arr = np.broadcast_to(arr, (n,))
    if arr.ndim != 1 or arr.shape[0] != n:
        raise StoreError(
            f"{what}: column '{col.name}' must be 1-D with {n} values like the others, got shape "
            f"{tuple(np.shape(value))}"
        )
    kind = arr.dtype.kind
    if _is_bool(col):
        if kind == "b":
            return arr.tolist()
        if kind in "iu":
            return (arr != 0).tolist()
        if kind == "f":
            values = (arr != 0).tolist()
            if not col.nullable and np.isnan(arr).any():
                raise StoreError(f"{what}: column '{col.name}' has NaN but may not be NULL")
            return _nan_to_none(values, arr)
        if kind == "O":
            values = [None if v is None else bool(v) for v in arr.tolist()]
        else:
            raise StoreError(f"{what}: column '{col.name}' must be boolean, got dtype {arr.dtype}")
    elif _is_int(col):
        if kind in "iub":
            return arr.astype(np.int64, copy=False).tolist()
        if kind == "f":
            if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
                raise StoreError(f"{what}: column '{col.name}' must hold integers, got {arr.dtype} values")
            return arr.astype(np.int64).tolist()
        if kind == "O":
            values = [None if v is None else int(v) for v in arr.tolist()]
        else:
            raise StoreError(f"{what}: column '{col.name}' must be integer, got dtype {arr.dtype}")
    elif _is_float(col):
        if kind in "fiub":
            farr = arr.astype(np.float64, copy=False)
            values = farr.tolist()
            if kind == "f":
                if not col.nullable and np.isnan(farr).any():
                    raise StoreError(f"{what}: column '{col.name}' has NaN but may not be NULL")
                values = _nan_to_none(values, farr)
            return values
        if kind == "O":
            values = [
                None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)
                for v in arr.tolist()
            ]
        else:
            raise StoreError(f"{what}: column '{col.name}' must be numeric, got dtype {arr.dtype}")
    else:
        raise AssertionError(col)
    if not col.nullable and any(v is None for v in values):
        raise StoreError(f"{what}: column '{col.name}' has missing values but may not be NULL")
    return values


def _column_lists(
    what: str, table: sa.Table, columns: Mapping[str, Any], required: Sequence[str]
) -> tuple[list[str], list[list], int]:
    """Validate a dict of columns against ``table``; return (names, value lists, row count)."""
    known = {c.name for c in table.columns if c.name not in ("run_id", "id")}
    columns = {k: _host_array(v) for k, v in columns.items()}
    unknown = sorted(set(columns) - known)
    if unknown:
        raise StoreError(f"{what}: unknown column(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    missing = [name for name in required if columns.get(name) is None]
    if missing:
        raise StoreError(f"{what}: missing required column(s) {', '.join(missing)}")
    n = None
    for name, value in columns.items():
        if value is None:
            continue
        if name == "extra" and isinstance(value, (list, tuple)):
            length = len(value)
        elif np.ndim(value) == 0:
            continue
        else:
            length = int(np.shape(value)[0])
        if n is None:
            n = length
        elif length != n:
            raise StoreError(f"{what}: columns have different lengths ({n} and {length} for '{name}')")
    if n is None:
        raise StoreError(f"{what}: at least one column must be an array (all values were scalars)")
    names, lists = [], []
    for col in table.columns:
        if col.name in columns and columns[col.name] is not None:
            names.append(col.name)
            lists.append(_convert(what, col, columns[col.name], n))
    return names, lists, n


# --------------------------------------------------------------------------------------------------
# Query results -> pandas


def _series(col: sa.Column, values: Sequence[Any]):
    import pandas as pd
    if _is_bool(col):  # values may be bools or (raw SQLite) 0/1 integers
        if not col.nullable:
            return np.array(values, dtype=bool)
        obj = np.array(values, dtype=object)
        mask = np.equal(obj, None)
        return pd.arrays.BooleanArray(np.where(mask, False, obj).astype(bool), mask)
    if _is_int(col):
        if col.nullable:
            return pd.array(list(values), dtype="Int64")
        return np.array(values, dtype=np.int64)
    if _is_float(col):
        return np.array(values, dtype=np.float64)
    if isinstance(col.type, m.UTCDateTime):
        return pd.to_datetime(pd.Series(list(values), dtype=object), utc=True)
    if col.name == "extra":
        return pd.Series([_from_json(v) for v in values], dtype=object)
    return pd.Series(list(values), dtype=object)


def _frame(rows: Sequence[Sequence[Any]], cols: Sequence[sa.Column]) -> pd.DataFrame:
    import pandas as pd
    data = list(zip(*rows)) if rows else [() for _ in cols]
    frame = pd.DataFrame({c.name: _series(c, v) for c, v in zip(cols, data)})
    frame.index = pd.RangeIndex(len(rows))
    return frame


def _is_missing(value: Any) -> bool:
    """None, NaN, pandas NA / NaT."""
    if value is None:
        return True
    if isinstance(value, float):
        return value != value
    pd = sys.modules.get("pandas")
    if pd is None:  # no pandas loaded: no pandas NA / NaT can exist (and listing need not import it)
        return False
    try:
        return bool(pd.isna(value))
    except (TypeError, ValueError):
        return False


def _row_dict(row) -> dict[str, Any]:
    out = dict(row._mapping)
    if "extra" in out:
        out["extra"] = _from_json(out["extra"])
    return out


# --------------------------------------------------------------------------------------------------
# The store


class Store:
    """The results database. Open with :meth:`Store.open`; use as a context manager or call close()."""

    def __init__(self, engine: Engine, url: str, *, readonly: bool = False):
        self.engine = engine
        self.url = url
        self.display_url = _shown(url)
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
        shown = _shown(resolved)
        store = cls(engine, resolved, readonly=readonly)
        try:
            if readonly:
                store._check_schema_readonly(shown)
            else:
                _migrate(engine, shown)
                store._check_file_identity()
        except StoreError:
            engine.dispose()
            raise
        except Exception as err:  # noqa: BLE001 - every way of failing to open is a StoreError
            engine.dispose()
            raise StoreError(f"cannot open database '{shown}': {_reason(err)}; {_FIX_HINT}") from None
        return store

    def _check_schema_readonly(self, shown: str) -> None:
        head, known = _script_info()
        with self.engine.connect() as conn:
            current = _current_revisions(conn)
            if current == {head}:
                return
            unknown = current - known
            if unknown:
                raise StoreError(
                    f"database '{shown}' is at schema revision {', '.join(sorted(unknown))}, which this ebtl "
                    f"does not know (newest known: {head}); upgrade ebtl or use another database ({_FIX_HINT})"
                )
            if not current:
                raise StoreError(
                    f"database '{shown}' has no ebtl tables yet; a writing command (ebtl teacher train, "
                    f"ebtl transfer) creates them ({_FIX_HINT})"
                )
            inspector = sa.inspect(conn)
            tables = set(inspector.get_table_names())
            absent_tables, absent_columns = set(), {}
            for table in m.metadata.sorted_tables:
                if table.name not in tables:
                    absent_tables.add(table.name)
                    continue
                have = {c["name"] for c in inspector.get_columns(table.name)}
                missing = {c.name for c in table.columns} - have
                if missing:
                    absent_columns[table.name] = frozenset(missing)
        self._absent_tables = frozenset(absent_tables)
        self._absent_columns = absent_columns
        self.schema_note = (
            f"database '{shown}' is at schema revision {', '.join(sorted(current))}, older than this ebtl's "
            f"{head}: shown as far as it goes; any writing command (train, transfer, resume, study run) migrates it"
        )
        if min(current) < IDENTITY_REVISION:   # revision ids are zero-padded numbers
            self.schema_note += (f" (until then a study finds none of its runs: revision {IDENTITY_REVISION} "
                                 f"rehashes them without the recipe's name)")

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
        """This SQLite file's identity (path, device, inode); None for other databases."""
        try:
            path = _sqlite_file(make_url(self.url))
        except sa_exc.ArgumentError:
            return None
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
        recorded = _from_json(text) if text else None
        if isinstance(recorded, dict) and (recorded.get("device"), recorded.get("inode")) == (here["device"], here["inode"]):
            if recorded.get("path") == here["path"]:
                return   # the common case: one small query
        with self._write("record the database's file") as conn:
            text = conn.execute(sa.select(t.c.value).where(t.c.key == self.FILE_KEY)).scalar_one_or_none()
            recorded = _from_json(text) if text else None
            if isinstance(recorded, dict) and _is_other_file(recorded, here):
                self._rekey(conn, recorded, here)
            stored = {"key": self.FILE_KEY, "value": _to_json(here)}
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
            raise StoreError(f"cannot {what}: {_reason(err)}") from None
        except Exception as err:  # noqa: BLE001 - SQLAlchemy-wrapped and raw driver errors alike
            if isinstance(err, (sa_exc.DBAPIError, *self._dbapi_error_types())):
                raise StoreError(
                    f"database error while trying to {what} in '{self.display_url}': {_reason(err)}"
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
                raise StoreError(f"database error while reading '{self.display_url}': {_reason(err)}") from None
            raise

    @staticmethod
    def _require_run(conn: Connection, run_id: int, what: str) -> None:
        found = conn.execute(sa.select(m.runs.c.id).where(m.runs.c.id == run_id)).first()
        if found is None:
            raise StoreError(f"cannot {what}: no run with id {run_id}; see `ebtl list runs`")

    # -- runs --------------------------------------------------------------------------------------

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
        _check_name(name)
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
            **_owner(),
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
                chosen = _check_name(suggestion)
            teacher = values["teacher_run_id"]
            if teacher is not None:
                self._require_run(conn, int(teacher), f"create run '{name}' (teacher run)")
            try:
                # a savepoint: on PostgreSQL a failed INSERT would otherwise abort the whole transaction
                with conn.begin_nested():
                    result = conn.execute(
                        sa.insert(m.runs).values(**{**values, "name": chosen, "created_at": _now()})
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
        now = _now()
        values: dict[str, Any] = {"status": status}
        if status == "running":
            values.update(started_at=now, finished_at=None, error=None, heartbeat_at=now, **_owner())
        elif status in m.TERMINAL_STATUSES:
            values.update(finished_at=now, heartbeat_at=now)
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
            self.last_error = _one_line(str(err)) or type(err).__name__
            return False
        self.last_error = None
        return True

    def heartbeat(self, run_id: int, step: int) -> None:
        """Record progress: current_step = step, heartbeat_at = now."""
        with self._write(f"record heartbeat of run {run_id}") as conn:
            result = conn.execute(
                sa.update(m.runs)
                .where(m.runs.c.id == int(run_id))
                .values(current_step=int(step), heartbeat_at=_now(), **_owner())
            )
            if result.rowcount == 0:
                raise StoreError(f"cannot record heartbeat: no run with id {run_id}; see `ebtl list runs`")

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

    def add_checkpoint(self, run_id: int, step: int, path: str | os.PathLike, sha256: str) -> int:
        """Record a checkpoint file; a second one at the same (run, step) replaces the first."""
        run_id, step = int(run_id), int(step)
        with self._write(f"add checkpoint of run {run_id}") as conn:
            self._require_run(conn, run_id, "add checkpoint")
            t = m.checkpoints
            conn.execute(sa.delete(t).where(t.c.run_id == run_id, t.c.step == step))
            result = conn.execute(
                sa.insert(t).values(run_id=run_id, step=step, path=str(path), sha256=sha256, created_at=_now())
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
            extra=_to_json(extra),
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
        names, lists, n = _column_lists(what, table, columns, required)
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
                text = _reason(err)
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

    def _dbapi_error_types(self) -> tuple[type, ...]:
        dbapi = getattr(self.engine.dialect, "dbapi", None) or getattr(self.engine.dialect, "loaded_dbapi", None)
        error = getattr(dbapi, "Error", None)
        return (error,) if isinstance(error, type) else ()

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
            conn.execute(t.insert().values(run_id=run_id, idx=idx, start_step=int(start_step), started_at=_now(),
                                           git_rev=git_rev, git_dirty=git_dirty,
                                           platform=json.dumps(platform, sort_keys=True)))
        return idx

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
            d = _row_dict(row)
            d.pop("run_id", None)
            d["platform"] = json.loads(d["platform"])
            out.append(d)
        return out

    def add_ood_scores(self, run_id: int, phi: Any, familiar: Any) -> int:
        """Store a teacher's energy scores on its fixed OOD set of target states (idx 0..n-1) with their
        ground-truth ``familiar`` labels, replacing any earlier set for the run. Returns n."""
        run_id = int(run_id)
        what = f"add OOD scores of run {run_id}"
        values = np.asarray(_host_array(phi), dtype=np.float64).reshape(-1)
        labels = np.asarray(_host_array(familiar)).reshape(-1)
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

    def resolve_run(self, ref: int | str) -> int:
        """The id of run ``ref`` (an id, a string of digits = id, or a name); StoreError if none."""
        return int(self.get_run(ref)["id"])

    def get_run(self, ref: int | str) -> dict[str, Any]:
        """A run as a dict of its columns. ``ref`` is an id, a digits-only string (an id), or a name."""
        if isinstance(ref, bool):
            raise StoreError(f"no run '{ref}'; see `ebtl list runs`")
        if isinstance(ref, (int, np.integer)):
            if not 0 <= int(ref) <= _MAX_ID:   # no run has it (and the driver cannot even send it)
                raise StoreError(f"no run '{ref}'; see `ebtl list runs`")
            cond = m.runs.c.id == int(ref)
        else:
            text = str(ref).strip()
            digits = text.isascii() and text.isdigit()
            if digits and int(text) > _MAX_ID:
                raise StoreError(f"no run '{text[:40]}{'...' if len(text) > 40 else ''}' (an id is below 2**63); "
                                 f"see `ebtl list runs`")
            cond = m.runs.c.id == int(text) if digits else m.runs.c.name == text
        with self._read() as conn:
            row = conn.execute(sa.select(*self._columns(m.runs)).where(cond)).first()
        if row is None:
            raise StoreError(f"no run '{ref}'; see `ebtl list runs`")
        run = _row_dict(row)
        run["stored_status"] = run["status"]
        run["status"] = self._derived_status(run, _now(), stale_after_s())
        return run

    # -- liveness ----------------------------------------------------------------------------------

    @staticmethod
    def _last_sign_of_life(run: Mapping[str, Any]) -> _dt.datetime | None:
        for key in ("heartbeat_at", "started_at", "created_at"):
            value = run.get(key)
            if not _is_missing(value):
                if hasattr(value, "to_pydatetime"):
                    value = value.to_pydatetime()
                return value
        return None

    @classmethod
    def _owner_gone(cls, run: Mapping[str, Any]) -> bool:
        """The run's recorded owner was a process on this machine that no longer exists."""
        pid, host = run.get("pid"), run.get("host")
        if _is_missing(pid) or _is_missing(host) or host != socket.gethostname()[:255]:
            return False
        return not _pid_alive(int(pid))

    @classmethod
    def _derived_status(cls, run: Mapping[str, Any], now: _dt.datetime, threshold_s: float) -> str:
        status = run.get("stored_status", run["status"])
        if status not in _LIVE_STATUSES:
            return status
        last = cls._last_sign_of_life(run)
        if last is None or (now - last).total_seconds() > threshold_s or cls._owner_gone(run):
            return "stale"
        return status

    def live_owner(self, run: int | str | Mapping[str, Any]) -> tuple[int | None, str | None] | None:
        """(pid, host) of the process that owns ``run`` (a ref or a get_run dict, re-read here) if the
        run is created/running and alive: its heartbeat is younger than the stale threshold and, when the
        owner is on this machine, its process exists. None when nobody owns it (finished, failed,
        interrupted, stale). pid/host may be None for a run made before migration 0002."""
        ref = run["id"] if isinstance(run, Mapping) else run
        current = self.get_run(ref)
        if current["status"] not in _LIVE_STATUSES:
            return None
        pid = current.get("pid")
        return (None if pid is None else int(pid), current.get("host"))

    def is_live(self, run: int | str | Mapping[str, Any]) -> bool:
        """Whether some process is (by its heartbeat) still working on ``run``; see :meth:`live_owner`."""
        return self.live_owner(run) is not None

    def require_not_live(self, run: int | str | Mapping[str, Any]) -> None:
        """Raise StoreError (one line) if ``run`` is still owned by a live process: for ``resume``."""
        owner = self.live_owner(run)
        if owner is None:
            return
        info = self.get_run(run["id"] if isinstance(run, Mapping) else run)
        pid, host = owner
        where = f"in pid {pid} on {host}" if pid is not None else "in another process"
        verb = "still running" if info["status"] == "running" else "being started"
        raise StoreError(
            f"run {info['id']} is {verb} {where}; stop it first (it counts as stale, and can be resumed, "
            f"{stale_after_s():g} s after its last heartbeat)"
        )

    def claim_run(self, run_id: int, extend_to: int | None = None) -> bool:
        """Take over an unfinished run nobody owns (interrupted, failed, or stale/dead): in one
        compare-and-swap UPDATE on the (status, heartbeat, pid, host) just read, make this process its
        owner. Exactly one of several processes claiming the same run wins; the others get False.
        A run this process already owns counts as claimed. ``extend_to``: a finished run that stopped
        before that step (a prefix, ``train.stop_at``) may be taken over too, to continue it."""
        run = self.get_run(run_id)
        stored = run.get("stored_status", run["status"])
        mine = _owner()
        if stored in _LIVE_STATUSES and run.get("pid") == mine["pid"] and run.get("host") == mine["host"]:
            return True
        extending = stored == "finished" and extend_to is not None and int(run["current_step"]) < int(extend_to)
        if (stored == "finished" and not extending) or (stored in _LIVE_STATUSES and run["status"] != "stale"):
            return False
        r = m.runs.c
        same = [r.id == int(run_id), r.status == stored]
        if extending:
            same.append(r.current_step == int(run["current_step"]))
        for col, value in (("heartbeat_at", run.get("heartbeat_at")), ("pid", run.get("pid")), ("host", run.get("host"))):
            same.append(r[col].is_(None) if _is_missing(value) else r[col] == value)
        with self._write(f"claim run {run_id}") as conn:
            # 'created' + a fresh heartbeat: every other claimer now sees a live owner
            result = conn.execute(sa.update(m.runs).where(*same).values(status="created", heartbeat_at=_now(), **mine))
        return result.rowcount == 1

    #: the run columns that decide the derived status (``stale``) of a created/running run
    _LIVENESS_COLUMNS = ("status", "heartbeat_at", "started_at", "created_at", "pid", "host")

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
        frame = pd.DataFrame({
            name: pd.Series(list(values), dtype=object) if name == "stored_status" else _series(m.runs.c[name], values)
            for name, values in zip(names, data)
        })
        frame.index = pd.RangeIndex(len(rows))
        return frame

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
                stored |= set(_LIVE_STATUSES)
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
            needed.update(_LIVENESS_COLUMNS)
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
            now, threshold = _now(), stale_after_s()
            for rec in records:
                rec["stored_status"] = rec["status"]
                rec["status"] = self._derived_status(rec, now, threshold)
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
        return _frame(rows, cols)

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
            return _frame([], cols)
        return self._select_frame(sa.select(*cols).where(t.c.run_id == int(run_id)).order_by(t.c.idx), cols, raw=True)

    def latest_checkpoint(self, run_id: int) -> dict[str, Any] | None:
        """The checkpoint with the highest step, as a dict, or None."""
        t = m.checkpoints
        with self._read() as conn:
            row = conn.execute(
                sa.select(t).where(t.c.run_id == int(run_id)).order_by(t.c.step.desc()).limit(1)
            ).first()
        return None if row is None else _row_dict(row)
