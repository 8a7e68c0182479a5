"""The schema's revisions and bringing a database to head: the migrations live in ``migrations/`` (shipped
in the wheel); their revision lines are read without importing alembic (a read-only command then pays
one small query), alembic itself runs only when a writing open finds an older schema. A read-only open
of an older schema learns what it lacks (:func:`schema_gaps`) and reads as far as it goes."""

from __future__ import annotations

import re
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine

from . import models as m
from .errors import FIX_HINT, StoreError

#: The Alembic migration environment, shipped inside the package (so a wheel install can open a database).
DB_DIR = Path(__file__).resolve().parent / "migrations"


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


def parse_versions(versions: Path) -> tuple[str, frozenset[str]] | None:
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


def script_info() -> tuple[str, frozenset[str]]:
    """(head revision, all known revisions) of migrations/versions; read once per process."""
    global _SCRIPT_INFO
    if _SCRIPT_INFO is None:
        info = parse_versions(DB_DIR / "versions")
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


def current_revisions(conn: Connection) -> set[str]:
    """The revisions the database is at (empty for a database alembic never touched): a plain query of
    ``alembic_version``, as alembic's ``MigrationContext.get_current_heads`` makes, without importing
    alembic."""
    if not sa.inspect(conn).has_table(_VERSION_TABLE.name):
        return set()
    return {str(v) for v in conn.execute(sa.select(_VERSION_TABLE.c.version_num)).scalars() if v is not None}


def migrate(engine: Engine, shown: str) -> None:
    head, known = script_info()
    with engine.connect() as conn:
        current = current_revisions(conn)
    if current == {head}:
        return  # the common case: one small query
    unknown = current - known
    if unknown:
        raise unknown_revision(shown, unknown, head)
    from alembic import command

    with engine.connect() as conn:
        conn.execution_options(ebtl_begin="BEGIN IMMEDIATE")
        with conn.begin():
            # Re-read under the write lock (SQLite) / advisory lock (PostgreSQL, in env.py): a process
            # that migrated meanwhile leaves nothing to do, and alembic re-checks the same way.
            command.upgrade(alembic_config(conn), "head")


def unknown_revision(shown: str, unknown: set[str], head: str) -> StoreError:
    """The error for a database at a revision this ebtl does not know (a newer one)."""
    return StoreError(
        f"database '{shown}' is at schema revision {', '.join(sorted(unknown))}, which this ebtl "
        f"does not know (newest known: {head}); upgrade ebtl or use another database ({FIX_HINT})"
    )


def schema_gaps(engine: Engine, shown: str) -> tuple[frozenset[str], dict[str, frozenset[str]], str] | None:
    """For a read-only open: None when the database is at head, else (the tables it lacks, the columns
    it lacks by table, one line saying so). A newer schema, or one with no ebtl tables, is refused."""
    head, known = script_info()
    with engine.connect() as conn:
        current = current_revisions(conn)
        if current == {head}:
            return None
        unknown = current - known
        if unknown:
            raise unknown_revision(shown, unknown, head)
        if not current:
            raise StoreError(
                f"database '{shown}' has no ebtl tables yet; a writing command (ebtl teacher train, "
                f"ebtl transfer) creates them ({FIX_HINT})"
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
    note = (
        f"database '{shown}' is at schema revision {', '.join(sorted(current))}, older than this ebtl's "
        f"{head}: shown as far as it goes; any writing command (train, transfer, resume, study run) migrates it"
    )
    if min(current) < IDENTITY_REVISION:   # revision ids are zero-padded numbers
        note += (f" (until then a study finds none of its runs: revision {IDENTITY_REVISION} "
                 f"rehashes them without the recipe's name)")
    return frozenset(absent_tables), absent_columns, note
