"""Engines with ebtl's connection settings: on SQLite WAL journaling, a busy timeout, foreign keys and
``BEGIN IMMEDIATE`` for writers (a ``connect`` / ``begin`` event), read-only connects that create no
files; on PostgreSQL a connect timeout and read-only sessions. Every way of failing is one line."""

from __future__ import annotations

import os
import random
import time
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy import exc as sa_exc
from sqlalchemy.engine import Engine, make_url

from .errors import FIX_HINT, StoreError, reason
from .urls import shown_url, sqlite_file

BUSY_TIMEOUT_S = 30.0


def install_sqlite_hooks(engine: Engine, readonly: bool = False) -> None:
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
            set_wal(cur)
            # WAL + NORMAL: a commit is atomic and survives a killed process; only an OS crash or power
            # loss can lose the last few commits (never corrupting the file).
            cur.execute("PRAGMA synchronous = NORMAL")
        finally:
            cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn):  # pragma: no cover - exercised through every transaction
        conn.exec_driver_sql(conn.get_execution_options().get("ebtl_begin", "BEGIN"))


def set_wal(cur) -> None:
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


def sqlite_readonly_connect(path: Path):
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


def check_writable(path: Path, shown: str) -> None:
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
            f"postgresql://user@host/dbname, or a bare file path); {FIX_HINT}"
        ) from None
    shown = shown_url(url)
    backend = parsed.get_backend_name()
    kwargs: dict[str, Any] = {}
    if backend == "sqlite":
        path = sqlite_file(parsed)
        if path is not None:
            if not path.parent.is_dir():
                raise StoreError(
                    f"cannot open database '{shown}': directory '{path.parent}' does not exist; "
                    f"create it or point --db / EBTL_DB elsewhere"
                )
            if path.is_dir():
                raise StoreError(
                    f"cannot open database '{shown}': '{path}' is a directory, not a database file; "
                    f"{FIX_HINT}"
                )
            if readonly and not path.exists():
                raise StoreError(f"no database at {path}; train a run first or pass --db")
            if not readonly:
                check_writable(path, shown)
        elif readonly:
            raise StoreError(f"cannot open database '{shown}' read-only: an in-memory database is always empty; {FIX_HINT}")
        kwargs["connect_args"] = {"timeout": BUSY_TIMEOUT_S}
        if readonly:
            # NullPool: each read gets a fresh connection, which re-decides mode=ro vs immutable=1 (a
            # writer that started meanwhile has made a -wal file whose commits must be seen)
            kwargs = {"creator": sqlite_readonly_connect(path), "poolclass": sa.pool.NullPool}
    else:
        kwargs["pool_pre_ping"] = True
        if backend == "postgresql" and parsed.get_driver_name() in ("psycopg", "psycopg2") and "connect_timeout" not in parsed.query:
            kwargs["connect_args"] = {"connect_timeout": 10}  # libpq waits forever by default
    try:
        engine = sa.create_engine(parsed, **kwargs)
    except sa_exc.NoSuchModuleError:
        raise StoreError(
            f"cannot open database '{shown}': unknown database type '{parsed.drivername}' "
            f"(e.g. sqlite, postgresql, postgresql+psycopg); {FIX_HINT}"
        ) from None
    except ImportError as err:
        hint = "pip install 'psycopg[binary]' and use postgresql+psycopg://" if backend == "postgresql" else ""
        raise StoreError(
            f"cannot open database '{shown}': its driver is not installed ({reason(err)}); "
            f"{hint + ', or ' if hint else 'install it or '}{FIX_HINT}"
        ) from None
    except Exception as err:  # noqa: BLE001 - bad arguments in the URL and the like
        raise StoreError(f"cannot open database '{shown}': {reason(err)}; {FIX_HINT}") from None
    if backend == "sqlite":
        install_sqlite_hooks(engine, readonly)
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
