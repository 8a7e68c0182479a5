"""Tables of the results database (SQLAlchemy Core).

The schema is owned by Alembic (``ebtl_core/store/migrations/versions``); these definitions are the in-code mirror used for
queries and for ``alembic revision --autogenerate``. ``tests/test_store.py`` checks that the migrated
schema and these tables agree, so a change here without a migration fails the tests.

Types are portable (SQLite, PostgreSQL, ...): no dialect-specific SQL. Step counters are BigInteger
(the Overcooked suite runs to billions of env steps). Timestamps are stored as UTC and always read back
as timezone-aware UTC datetimes (:class:`UTCDateTime`).
"""

from __future__ import annotations

import datetime as _dt

from sqlalchemy import (
    BigInteger,
    Boolean,
    Column,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Table,
    Text,
    UniqueConstraint,
)
from sqlalchemy.types import TypeDecorator

RUN_KINDS = ("teacher", "transfer")
RUN_STATUSES = ("created", "running", "finished", "failed", "interrupted")
TERMINAL_STATUSES = ("finished", "failed", "interrupted")
#: ``stale`` is never stored: list_runs/get_run report it for a running/created run whose heartbeat is old.
DERIVED_STATUSES = ("stale",)
LISTABLE_STATUSES = RUN_STATUSES + DERIVED_STATUSES
#: Run names: at most this many characters on every backend (the column is wider, String(255)).
NAME_MAX_LENGTH = 200
#: Tags and notes (0007): at most this many characters (the key column is String(64); values and notes
#: are Text, the limits are ebtl's)
TAG_KEY_MAX_LENGTH = 64
TAG_VALUE_MAX_LENGTH = 256
NOTE_MAX_LENGTH = 4000

# Deterministic constraint names, so later migrations (including SQLite batch mode) can refer to them.
NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

metadata = MetaData(naming_convention=NAMING_CONVENTION)


class UTCDateTime(TypeDecorator):
    """A timestamp stored in UTC and returned timezone-aware (UTC) on every backend.

    SQLite has no time zones (SQLAlchemy stores naive ISO strings); PostgreSQL stores ``timestamptz``.
    Naive datetimes given to it are taken to be UTC already.
    """

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value, dialect):
        if value is None:
            return None
        if value.tzinfo is not None:
            value = value.astimezone(_dt.timezone.utc)
        if dialect.name == "sqlite":
            return value.replace(tzinfo=None)
        return value if value.tzinfo is not None else value.replace(tzinfo=_dt.timezone.utc)

    def process_result_value(self, value, dialect):
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=_dt.timezone.utc)
        return value.astimezone(_dt.timezone.utc)


def _run_fk(ondelete: str = "CASCADE") -> ForeignKey:
    return ForeignKey("runs.id", ondelete=ondelete)


runs = Table(
    "runs",
    metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("kind", String(16), nullable=False),  # teacher | transfer
    Column("name", String(255), nullable=False),
    Column("status", String(16), nullable=False),  # created | running | finished | failed | interrupted
    Column("method", String(64), nullable=True),
    Column("env", String(255), nullable=False),
    Column("seed", Integer, nullable=False),
    Column("teacher_run_id", Integer, ForeignKey("runs.id", ondelete="SET NULL"), nullable=True),
    Column("recipe_text", Text, nullable=False),
    Column("recipe_hash", String(128), nullable=False),
    Column("recipe_path", Text, nullable=True),
    Column("command", Text, nullable=True),
    Column("git_rev", String(64), nullable=True),
    Column("total_steps", BigInteger, nullable=False),
    Column("current_step", BigInteger, nullable=False, default=0),
    Column("created_at", UTCDateTime, nullable=False),
    Column("started_at", UTCDateTime, nullable=True),
    Column("finished_at", UTCDateTime, nullable=True),
    Column("heartbeat_at", UTCDateTime, nullable=True),
    Column("error", Text, nullable=True),
    Column("device", String(64), nullable=False, default="cpu"),
    # 0002: who runs it (written by heartbeat and set_status(..., "running")), and a transfer run's
    # resolved energy quantile q and threshold tau (tau is -inf for q = -1, stored as such)
    Column("pid", Integer, nullable=True),
    Column("host", String(255), nullable=True),
    Column("quantile", Float, nullable=True),
    Column("tau", Float, nullable=True),
    # 0005: the checkout had uncommitted changes when the run was created (NULL: unknown)
    Column("git_dirty", Boolean, nullable=True),
    # 0007: a note about the run (--note at start, `ebtl note`); metadata, not identity
    Column("note", Text, nullable=True),
    UniqueConstraint("name"),
    Index(None, "kind", "status"),
    Index(None, "teacher_run_id"),
)

checkpoints = Table(
    "checkpoints",
    metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("run_id", Integer, _run_fk(), nullable=False),
    Column("step", BigInteger, nullable=False),
    Column("path", Text, nullable=False),
    Column("sha256", String(64), nullable=False),
    Column("created_at", UTCDateTime, nullable=False),
    UniqueConstraint("run_id", "step"),
)

evaluations = Table(
    "evaluations",
    metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("run_id", Integer, _run_fk(), nullable=False),
    Column("step", BigInteger, nullable=False),
    Column("episodes", Integer, nullable=False),
    Column("mean_return", Float, nullable=False),
    Column("std_return", Float, nullable=False),
    Column("success_rate", Float, nullable=True),
    Column("extra", Text, nullable=True),  # JSON text
    Index(None, "run_id", "step"),
)

episodes = Table(
    "episodes",
    metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("run_id", Integer, _run_fk(), nullable=False),
    Column("global_step", BigInteger, nullable=False),
    Column("env_index", Integer, nullable=False),
    Column("ret", Float, nullable=False),
    Column("length", Integer, nullable=False),
    Column("success", Float, nullable=True),
    Column("extra", Text, nullable=True),  # JSON text
    Index(None, "run_id", "global_step"),
)

metrics = Table(
    "metrics",
    metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("run_id", Integer, _run_fk(), nullable=False),
    Column("step", BigInteger, nullable=False),
    Column("name", String(128), nullable=False),
    Column("value", Float, nullable=True),
    Index(None, "run_id", "name", "step"),
    Index(None, "run_id", "step"),
)

# The per-step record: many rows, so no surrogate id. The primary key (run_id, global_step, env_index)
# is also the (run_id, global_step) index. On SQLite the table is WITHOUT ROWID: rows live in the
# primary-key B-tree itself (one B-tree instead of table + index: smaller and faster to append to).
# 0006: a run's step records as compressed columnar blocks (ebtl_core/store/blocks.py), one row per
# stretch of global steps [start_step, stop_step); the guidance counts of its rows beside the bytes, so
# guidance_counts is a SUM without decoding. (0001-0005 kept a row per step in ``steps``.)
step_blocks = Table(
    "step_blocks",
    metadata,
    Column("run_id", Integer, _run_fk(), primary_key=True, autoincrement=False),
    Column("start_step", BigInteger, primary_key=True, autoincrement=False),
    Column("stop_step", BigInteger, nullable=False),
    Column("rows", Integer, nullable=False),
    Column("recorded", Integer, nullable=False),   # rows with a guided value
    Column("guided", Integer, nullable=False),
    Column("correct", Integer, nullable=False),    # guided in a familiar state
    Column("incorrect", Integer, nullable=False),  # guided elsewhere
    Column("familiar", Integer, nullable=False),
    Column("data", LargeBinary, nullable=False),
)

energy_scores = Table(
    "energy_scores",
    metadata,
    Column("run_id", Integer, _run_fk(), primary_key=True, autoincrement=False),
    Column("idx", Integer, primary_key=True, autoincrement=False),
    Column("phi", Float, nullable=False),
    sqlite_with_rowid=False,
)

# 0002: a teacher's energy scores on its fixed OOD set of target states, with ground-truth labels
ood_scores = Table(
    "ood_scores",
    metadata,
    Column("run_id", Integer, _run_fk(), primary_key=True, autoincrement=False),
    Column("idx", Integer, primary_key=True, autoincrement=False),
    Column("phi", Float, nullable=False),
    Column("familiar", Boolean, nullable=False),
    sqlite_with_rowid=False,
)

# 0005: one row each time a run starts training (first start, every resume): the numeric platform
# (JSON: CPU, torch's kernel ISA, library versions, threads) and the code revision of that stretch
run_segments = Table(
    "run_segments",
    metadata,
    Column("run_id", Integer, _run_fk(), primary_key=True, autoincrement=False),
    Column("idx", Integer, primary_key=True, autoincrement=False),
    Column("start_step", BigInteger, nullable=False),
    Column("started_at", UTCDateTime, nullable=False),
    Column("git_rev", String(64), nullable=True),
    Column("git_dirty", Boolean, nullable=True),
    Column("platform", Text, nullable=False),
)

# 0007: a run's tags (`ebtl tag RUN key=value`), one value per key; metadata, never part of its identity
run_tags = Table(
    "run_tags",
    metadata,
    Column("run_id", Integer, _run_fk(), primary_key=True, autoincrement=False),
    Column("key", String(TAG_KEY_MAX_LENGTH), primary_key=True),
    Column("value", Text, nullable=False),
)

# 0002: facts about the database itself; key 'database_id' holds a UUID made by the migration that
# created the table (artifacts live under a directory named after it)
meta = Table(
    "meta",
    metadata,
    Column("key", String(64), primary_key=True),
    Column("value", Text, nullable=False),
)

#: Columns of ``steps`` that ``add_steps`` requires; every other column may be left out (-> NULL).
STEP_REQUIRED = ("global_step", "env_index", "episode_step", "action", "reward", "done")
#: The step columns a frame of ``Store.steps`` has, in order (each block stores the ones a run produced).
STEP_COLUMNS = ("global_step", "env_index", "episode_step", "phi", "tau", "delta", "in_distribution", "guided",
                "familiar", "correct", "action", "reward", "done", "cell_x", "cell_y", "facing")
EPISODE_REQUIRED = ("global_step", "env_index", "ret", "length")
