"""Where a database is and where its files go: the database URL (``--db`` / ``EBTL_DB`` / ``./ebtl.db``),
the SQLite file behind a URL, the URL as messages show it, where the artifacts directories lie, and a
file's sha256. No engine is made here (``engine.py``); the Ray executor uses these too."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from sqlalchemy import exc as sa_exc
from sqlalchemy.engine import URL, make_url

from ebtl_core.store.errors import StoreError


DEFAULT_DB_NAME = "ebtl.db"
ARTIFACTS_DIR_NAME = "ebtl-artifacts"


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


def sqlite_file(url: URL) -> Path | None:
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


def sqlite_path(db_url: str) -> Path | None:
    """The file behind the SQLite URL ``db_url`` (a string), or None: in-memory, not SQLite, or not a URL."""
    try:
        return sqlite_file(make_url(db_url))
    except sa_exc.ArgumentError:
        return None


def is_sqlite_url(db_url: str) -> bool:
    """Whether ``db_url`` names a SQLite database (a file or in memory)."""
    return db_url.strip().lower().startswith("sqlite")


def absolute_url(db_url: str) -> str | None:
    """``db_url`` as another process with another working directory must see it: a SQLite file by its
    absolute path (a ``file:`` URI unchanged), any other database unchanged; None for an in-memory
    SQLite database, which no two processes share."""
    if not is_sqlite_url(db_url):
        return db_url
    url = make_url(db_url)
    path = sqlite_file(url)
    if path is None:
        return None
    return db_url if str(url.database).startswith("file:") else url.set(database=str(path)).render_as_string(hide_password=False)


def shown_url(url: str) -> str:
    """``url`` for messages: as given, with any password masked."""
    try:
        parsed = make_url(url)
    except Exception:  # noqa: BLE001 - only for display
        return str(url)
    return str(url) if parsed.password is None else parsed.render_as_string(hide_password=True)


def artifacts_base_dir(db_url: str | None = None) -> Path:
    """The directory that holds the artifact directories of databases: env ``EBTL_ARTIFACTS``, else
    ``ebtl-artifacts/`` next to the SQLite file, else ``./ebtl-artifacts`` (server databases, in-memory
    SQLite). Each database's own files go in ``<this>/<database UUID>/`` (:func:`default_artifacts_dir`)."""
    env = os.environ.get("EBTL_ARTIFACTS", "").strip()
    if env:
        return _a_directory(Path(env).expanduser().absolute(), "EBTL_ARTIFACTS")
    path = sqlite_path(resolve_db_url(db_url))
    if path is not None:
        return _a_directory(path.parent / ARTIFACTS_DIR_NAME, "the artifacts directory")
    return _a_directory(Path.cwd() / ARTIFACTS_DIR_NAME, "the artifacts directory")


def _a_directory(path: Path, what: str) -> Path:
    """``path``, unless something other than a directory is there (a checkpoint write would fail on
    it half-way with a message about the database)."""
    if path.exists() and not path.is_dir():
        raise StoreError(f"{what} {path} is a file, not a directory; point EBTL_ARTIFACTS at a directory "
                         f"(it is made if missing) or move the file")
    return path


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """The hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            digest.update(block)
    return digest.hexdigest()
