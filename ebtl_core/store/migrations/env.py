"""Alembic environment for the ebtl results database.

Two ways in:
- programmatically, from ``ebtl_core.store.Store.open``: the caller passes an open connection (already
  inside a write transaction) in ``config.attributes["connection"]``; it is reused as is, so the whole
  upgrade is one transaction and SQLite's pragmas (WAL, busy timeout, foreign keys) apply;
- from the alembic command line (``alembic -c ebtl_core/store/migrations/alembic.ini ...``): the database is ``-x db=URL``, else
  ``EBTL_DB``, else ``./ebtl.db`` (the same rule as ``ebtl --db``), and the engine is built the way ebtl
  builds it.
"""

from __future__ import annotations

from logging.config import fileConfig

from alembic import context

from ebtl_core.store.models import metadata as target_metadata

config = context.config

# Only the command line configures logging; a library call must not reconfigure the host's logging.
if config.config_file_name is not None and "connection" not in config.attributes:
    fileConfig(config.config_file_name, disable_existing_loggers=False)

# Serialises concurrent first-time migrations on PostgreSQL (any constant works; this is "ebtl").
_PG_LOCK_KEY = 0x6562746C


def _url() -> str:
    from ebtl_core.store.urls import resolve_db_url

    return resolve_db_url(context.get_x_argument(as_dictionary=True).get("db"))


def _configure_and_run(connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=target_metadata,
        compare_type=True,
        render_as_batch=connection.dialect.name == "sqlite",
    )
    with context.begin_transaction():
        if connection.dialect.name == "postgresql":
            connection.exec_driver_sql(f"SELECT pg_advisory_xact_lock({_PG_LOCK_KEY})")
        context.run_migrations()


def run_migrations_offline() -> None:
    url = _url()
    context.configure(
        url=url,
        target_metadata=target_metadata,
        literal_binds=True,
        dialect_opts={"paramstyle": "named"},
        render_as_batch=url.startswith("sqlite"),
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _configure_and_run(connection)
        return
    from ebtl_core.store.engine import make_engine

    engine = make_engine(_url())
    try:
        with engine.connect() as connection:
            _configure_and_run(connection)
            connection.commit()
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
