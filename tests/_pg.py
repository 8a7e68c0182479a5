"""Shared test support: the PostgreSQL test server (if any) and the backend fixture parameters.

    EBTL_TEST_PG_URL=postgresql+psycopg://user@127.0.0.1:5433/ebtl_test   # run the postgres-marked tests
    EBTL_REQUIRE_PG=1                                                      # and fail (not skip) without one

The tests WIPE the ``public`` schema of that database before each use. ``EBTL_TEST_POSTGRES_URL`` (the
older name) is read too. Under pytest-xdist each worker gets a database of its own beside it
(``ebtl_test_gw0``, ...; created on first use, so the URL's role needs CREATEDB), so two workers never
wipe each other's tables.
"""

from __future__ import annotations

import os

import pytest

PG_URL = os.environ.get("EBTL_TEST_PG_URL") or os.environ.get("EBTL_TEST_POSTGRES_URL") or None
REQUIRE_PG = os.environ.get("EBTL_REQUIRE_PG", "").strip() not in ("", "0")

#: ``@pytest.fixture(params=BACKENDS)``: every such test runs on SQLite, and on PostgreSQL (marked
#: ``postgres``) when a server is configured.
BACKENDS = ["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)]


def require_pg() -> str:
    """The PostgreSQL test URL (this xdist worker's own database); skips the test without one (fails it
    when EBTL_REQUIRE_PG=1)."""
    if PG_URL:
        return _worker_database(PG_URL, os.environ.get("PYTEST_XDIST_WORKER", ""))
    if REQUIRE_PG:
        pytest.fail("EBTL_REQUIRE_PG=1 but EBTL_TEST_PG_URL is not set: no PostgreSQL server to test against")
    pytest.skip("PostgreSQL test: set EBTL_TEST_PG_URL=postgresql+psycopg://... to run it")


_WORKER_URLS: dict[str, str] = {}


def _worker_database(url: str, worker: str) -> str:
    """``url`` itself outside xdist; else the same server's database ``<name>_<worker>``, created once."""
    if not worker:
        return url
    if url not in _WORKER_URLS:
        import sqlalchemy as sa

        base = sa.engine.make_url(url)
        if not base.database:
            pytest.fail(f"EBTL_TEST_PG_URL names no database ({base.render_as_string()}): add /ebtl_test")
        name = f"{base.database}_{worker}"
        engine = sa.create_engine(base, isolation_level="AUTOCOMMIT")
        try:
            with engine.connect() as conn:
                if conn.exec_driver_sql("SELECT 1 FROM pg_database WHERE datname = %s", (name,)).first() is None:
                    conn.exec_driver_sql(f"CREATE DATABASE {conn.dialect.identifier_preparer.quote(name)}")
        except sa.exc.DBAPIError as e:
            pytest.fail(f"cannot create the worker's test database {name!r} ({base.render_as_string()}): {e.orig}; "
                        "grant the role CREATEDB, or run the suite in one process (pytest -n 0)")
        finally:
            engine.dispose()
        _WORKER_URLS[url] = base.set(database=name).render_as_string(hide_password=False)
    return _WORKER_URLS[url]


def wipe_postgres(url: str) -> None:
    """Drop everything in the test database's public schema."""
    import sqlalchemy as sa

    engine = sa.create_engine(url)
    try:
        with engine.begin() as conn:
            conn.exec_driver_sql("DROP SCHEMA public CASCADE")
            conn.exec_driver_sql("CREATE SCHEMA public")
    finally:
        engine.dispose()


def backend_url(backend: str, sqlite_path) -> str:
    """A fresh, empty database of ``backend``: the SQLite file ``sqlite_path`` or the wiped PG database."""
    if backend == "postgresql":
        url = require_pg()
        wipe_postgres(url)
        return url
    return str(sqlite_path)
