"""Tests of the results database (ebtl_core.store): schema, migrations, writes, queries, errors."""

from __future__ import annotations

import datetime as dt
import logging
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import sqlalchemy as sa

from ebtl_core.store import Store, StoreError, artifacts_base_dir, default_artifacts_dir, models, resolve_db_url
from ebtl_core.store.bench import make_batch, measure
from ebtl_core.store.migrate import script_info as _script_info

from _pg import BACKENDS, backend_url

ROOT = Path(__file__).resolve().parents[1]

UTC = dt.timezone.utc


@pytest.fixture()
def db_path(tmp_path: Path) -> Path:
    return tmp_path / "ebtl.db"


@pytest.fixture(params=BACKENDS)
def store(request, db_path: Path):
    """A fresh Store on SQLite, and on PostgreSQL when EBTL_TEST_PG_URL is set (tests/_pg.py)."""
    with Store.open(backend_url(request.param, db_path)) as s:
        yield s


def new_run(store: Store, name: str = "t1", **kw) -> int:
    args = dict(
        kind="teacher",
        name=name,
        env="minigrid/alt_goal/source",
        seed=0,
        recipe_text="a: 1\n",
        recipe_hash="abc123",
        total_steps=1000,
    )
    args.update(kw)
    return store.create_run(**args)


def one_line_store_error(excinfo) -> str:
    msg = str(excinfo.value)
    assert msg and "\n" not in msg
    return msg


# --------------------------------------------------------------------------------------------------
# URLs and locations


def test_resolve_db_url_precedence(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("EBTL_DB", raising=False)
    assert resolve_db_url(None) == f"sqlite:///{tmp_path / 'ebtl.db'}"
    monkeypatch.setenv("EBTL_DB", "sqlite:////env/x.db")
    assert resolve_db_url(None) == "sqlite:////env/x.db"
    assert resolve_db_url("") == "sqlite:////env/x.db"
    assert resolve_db_url("postgresql://u@h/db") == "postgresql://u@h/db"
    # a bare path is a SQLite file, made absolute against the cwd
    assert resolve_db_url("sub/r.db") == f"sqlite:///{tmp_path / 'sub' / 'r.db'}"
    assert resolve_db_url("/abs/r.db") == "sqlite:////abs/r.db"
    monkeypatch.setenv("EBTL_DB", "envfile.db")
    assert resolve_db_url(None) == f"sqlite:///{tmp_path / 'envfile.db'}"


def test_artifacts_base_dir(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("EBTL_ARTIFACTS", raising=False)
    assert artifacts_base_dir("sqlite:////data/runs/ebtl.db") == Path("/data/runs/ebtl-artifacts")
    assert artifacts_base_dir("/data/x.db") == Path("/data/ebtl-artifacts")
    assert artifacts_base_dir("postgresql://u@h/db") == tmp_path / "ebtl-artifacts"
    assert artifacts_base_dir("sqlite://") == tmp_path / "ebtl-artifacts"
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    assert artifacts_base_dir("sqlite:////data/runs/ebtl.db") == tmp_path / "art"


def test_default_artifacts_dir_adds_the_database_uuid(monkeypatch, tmp_path):
    monkeypatch.delenv("EBTL_ARTIFACTS", raising=False)
    db = tmp_path / "r.db"
    with Store.open(str(db)) as s:
        db_id = s.database_id
        assert s.artifacts_dir == tmp_path / "ebtl-artifacts" / db_id
        assert s.run_dir(3) == tmp_path / "ebtl-artifacts" / db_id / "run-3"
    assert default_artifacts_dir(str(db)) == tmp_path / "ebtl-artifacts" / db_id  # read from the database
    assert default_artifacts_dir("/data/x.db", database_id="abc") == Path("/data/ebtl-artifacts/abc")
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))  # overrides the base; the UUID stays
    assert default_artifacts_dir(str(db)) == tmp_path / "art" / db_id
    with pytest.raises(StoreError) as ei:
        default_artifacts_dir(str(tmp_path / "none.db"))
    assert "no database at" in one_line_store_error(ei)
    assert not (tmp_path / "none.db").exists()


def test_open_uses_env_and_default(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("EBTL_DB", raising=False)
    with Store.open() as s:
        assert s.url == f"sqlite:///{tmp_path / 'ebtl.db'}"
    assert (tmp_path / "ebtl.db").exists()
    monkeypatch.setenv("EBTL_DB", str(tmp_path / "other.db"))
    with Store.open() as s:
        new_run(s)
    assert (tmp_path / "other.db").exists()


# --------------------------------------------------------------------------------------------------
# Connection settings, migrations


def test_sqlite_pragmas(db_path):
    with Store.open(str(db_path)) as store, store.engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 30000


def test_migrated_schema_matches_models(store):
    from alembic.autogenerate import compare_metadata
    from alembic.runtime.migration import MigrationContext

    from ebtl_core.store.migrate import script_info as _script_info

    with store.engine.connect() as conn:
        ctx = MigrationContext.configure(conn, opts={"compare_type": True})
        assert ctx.get_current_heads() == (_script_info()[0],)
        assert compare_metadata(ctx, models.metadata) == []
        tables = set(sa.inspect(conn).get_table_names())
    assert {"runs", "checkpoints", "evaluations", "episodes", "metrics", "step_blocks", "run_segments", "energy_scores"} <= tables


def test_reopen_existing_database_is_idempotent_and_quick(db_path):
    with Store.open(str(db_path)) as s:
        run_id = new_run(s)
    t0 = time.perf_counter()
    for _ in range(3):
        with Store.open(f"sqlite:///{db_path}") as s:
            assert s.get_run(run_id)["name"] == "t1"
    assert (time.perf_counter() - t0) / 3 < 0.5
    with sa.create_engine(f"sqlite:///{db_path}").connect() as conn:
        assert conn.exec_driver_sql("SELECT version_num FROM alembic_version").scalars().all() == [_script_info()[0]]


def _upgrade_to(db_path: Path, revision: str, direction: str = "upgrade") -> None:
    """Bring a SQLite file to ``revision`` with alembic (as an older ebtl would have left it);
    ``direction="downgrade"`` goes down to it."""
    from alembic import command

    from ebtl_core.store import alembic_config, make_engine

    engine = make_engine(f"sqlite:///{db_path}")
    try:
        with engine.connect() as conn:
            conn.execution_options(ebtl_begin="BEGIN IMMEDIATE")
            with conn.begin():
                getattr(command, direction)(alembic_config(conn), revision)
    finally:
        engine.dispose()


def test_database_at_0001_migrates_to_head_keeping_its_runs(db_path):
    _upgrade_to(db_path, "0001")
    engine = sa.create_engine(f"sqlite:///{db_path}")
    with engine.begin() as conn:
        conn.exec_driver_sql(
            "INSERT INTO runs (kind, name, status, env, seed, recipe_text, recipe_hash, total_steps, "
            "current_step, created_at, device) VALUES ('teacher', 'old-teacher', 'finished', "
            "'minigrid/alt_goal/source', 0, 'a: 1', 'h', 100, 100, '2026-01-01 00:00:00.000000', 'cpu')"
        )
        conn.exec_driver_sql("INSERT INTO energy_scores (run_id, idx, phi) VALUES (1, 0, 1.5), (1, 1, 2.5)")
        conn.exec_driver_sql(
            "INSERT INTO checkpoints (run_id, step, path, sha256, created_at) "
            "VALUES (1, 100, '/x/ckpt-100.pt', 'ab', '2026-01-01 00:00:00.000000')"
        )
        assert conn.exec_driver_sql("SELECT version_num FROM alembic_version").scalar() == "0001"
    engine.dispose()
    with Store.open(str(db_path)) as s:
        run = s.get_run("old-teacher")
        assert run["status"] == "finished" and run["current_step"] == 100
        assert run["pid"] is None and run["host"] is None and run["quantile"] is None and run["tau"] is None
        assert s.energy_scores(run["id"]).tolist() == [1.5, 2.5]
        assert s.latest_checkpoint(run["id"])["path"] == "/x/ckpt-100.pt"
        assert s.ood_scores(run["id"]).empty
        db_id = s.database_id
        assert len(db_id) == 36 and db_id.count("-") == 4
        new = new_run(s, "new-after-migration")
        assert s.get_run(new)["id"] == 2
    with Store.open(str(db_path)) as s:  # the UUID is made once, at migration, and kept
        assert s.database_id == db_id
        from alembic.autogenerate import compare_metadata
        from alembic.runtime.migration import MigrationContext

        with s.engine.connect() as conn:
            assert compare_metadata(MigrationContext.configure(conn, opts={"compare_type": True}), models.metadata) == []


def test_0004_rehashes_runs_without_the_recipe_name_and_leaves_unreproducible_hashes(db_path):
    """Revision 0004: a run whose stored hash the old rule (name included) reproduces gets the new
    Recipe.hash() (what a study plans now, so it is still found); a run whose hash is not reproducible
    from its recipe, or whose recipe is not one, keeps its hash. The downgrade restores the old ones."""
    import importlib.util

    from ebtl_core.recipe import load_recipe

    spec = importlib.util.spec_from_file_location("rev0004", ROOT / "ebtl_core/store/migrations/versions/0004_identity_without_recipe_name.py")
    rev = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rev)
    recipe = load_recipe(ROOT / "recipes/minigrid/alt_goal/teacher.yaml")
    renamed = recipe.model_copy(update={"name": "another-name"})
    assert recipe.hash() == renamed.hash()                       # the name is a label, not identity
    assert recipe.model_copy(update={"seed": 3}).hash() != recipe.hash()
    old, new = rev.hashes(recipe)
    assert new == recipe.hash() and old != new and rev.hashes(renamed)[0] != old   # the old rule counted the name
    _upgrade_to(db_path, "0003")
    engine = sa.create_engine(f"sqlite:///{db_path}")
    with engine.begin() as conn:
        for name, text, stored in (("kept-by-rule", recipe.to_yaml(), old), ("unreproducible", recipe.to_yaml(), "elsewhere"),
                                   ("not-a-recipe", "a: 1", "h")):
            conn.execute(sa.text(
                "INSERT INTO runs (kind, name, status, env, seed, recipe_text, recipe_hash, total_steps, current_step, "
                "created_at, device) VALUES ('teacher', :n, 'finished', 'minigrid-alt_goal-source', 0, :t, :h, 1, 1, "
                "'2026-01-01 00:00:00.000000', 'cpu')"), {"n": name, "t": text, "h": stored})
    engine.dispose()
    with Store.open(str(db_path), readonly=True) as s:          # read-only: not migrated, and says what that means
        assert "finds none of its runs" in s.schema_note and s.get_run("kept-by-rule")["recipe_hash"] == old
    with Store.open(str(db_path)) as s:                         # a writing open migrates to head
        assert {n: s.get_run(n)["recipe_hash"] for n in ("kept-by-rule", "unreproducible", "not-a-recipe")} == \
            {"kept-by-rule": new, "unreproducible": "elsewhere", "not-a-recipe": "h"}
    _upgrade_to(db_path, "0003", "downgrade")
    with sa.create_engine(f"sqlite:///{db_path}").connect() as conn:
        assert conn.exec_driver_sql("SELECT recipe_hash FROM runs ORDER BY id").scalars().all() == [old, "elsewhere", "h"]


def test_each_database_has_its_own_uuid(tmp_path):
    ids = set()
    for name in ("a.db", "b.db"):
        with Store.open(str(tmp_path / name)) as s:
            ids.add(s.database_id)
    with Store.open("sqlite://") as s:
        ids.add(s.database_id)
    assert len(ids) == 3 and None not in ids


def test_newer_schema_revision_is_refused(db_path):
    Store.open(str(db_path)).close()
    engine = sa.create_engine(f"sqlite:///{db_path}")
    with engine.begin() as conn:
        conn.exec_driver_sql("UPDATE alembic_version SET version_num = '9999'")
    engine.dispose()
    with pytest.raises(StoreError) as ei:
        Store.open(str(db_path))
    assert "9999" in one_line_store_error(ei)


def test_in_memory_database():
    with Store.open("sqlite://") as s:
        run_id = new_run(s)
        s.add_steps(run_id, make_batch(16, 0))
        assert len(s.steps(run_id)) == 16


# --------------------------------------------------------------------------------------------------
# Errors on open


@pytest.mark.parametrize(
    "url, needle",
    [
        ("postgresql://user:secret@127.0.0.1:1/ebtl", "postgresql://user:***@127.0.0.1:1/ebtl"),
        ("nosuchdb://x/y", "unknown database type 'nosuchdb'"),
        ("://nothing", "not a database URL"),
    ],
)
def test_open_bad_url_is_one_line_store_error(url, needle):
    with pytest.raises(StoreError) as ei:
        Store.open(url)
    msg = one_line_store_error(ei)
    assert needle in msg
    assert "--db" in msg and "EBTL_DB" in msg
    assert "secret" not in msg


def test_open_sqlite_in_missing_directory(tmp_path):
    target = tmp_path / "no" / "such" / "dir" / "ebtl.db"
    for url in (str(target), f"sqlite:///{target}"):
        with pytest.raises(StoreError) as ei:
            Store.open(url)
        msg = one_line_store_error(ei)
        assert str(target.parent) in msg and "does not exist" in msg
    assert not target.parent.exists()


def test_open_unreadable_sqlite_targets(tmp_path):
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"this is not a sqlite database, just some bytes" * 100)
    with pytest.raises(StoreError) as ei:
        Store.open(str(junk))
    assert "not a database" in one_line_store_error(ei)
    with pytest.raises(StoreError) as ei:
        Store.open(str(tmp_path))  # a directory
    assert "directory" in one_line_store_error(ei)


# --------------------------------------------------------------------------------------------------
# Runs


def test_create_and_get_run(store):
    tid = new_run(store, "teacher-a", recipe_path="recipes/minigrid/alt_goal/teacher.yaml", git_rev="deadbeef")
    sid = new_run(
        store,
        "ebtl-a",
        kind="transfer",
        method="ebtl",
        env="minigrid/alt_goal/target",
        seed=3,
        teacher_run_id=tid,
        command="ebtl transfer ...",
        device="cuda:0",
    )
    assert isinstance(tid, int) and sid > tid
    run = store.get_run(sid)
    assert run == store.get_run(str(sid)) == store.get_run("ebtl-a")
    assert run["kind"] == "transfer" and run["method"] == "ebtl" and run["teacher_run_id"] == tid
    assert run["status"] == "created" and run["current_step"] == 0 and run["seed"] == 3
    assert run["device"] == "cuda:0" and run["command"] == "ebtl transfer ..."
    assert run["created_at"].tzinfo is not None and run["created_at"].utcoffset() == dt.timedelta(0)
    assert abs(dt.datetime.now(UTC) - run["created_at"]) < dt.timedelta(minutes=1)
    assert run["started_at"] is None and run["finished_at"] is None and run["error"] is None
    t = store.get_run("teacher-a")
    assert t["recipe_text"] == "a: 1\n" and t["recipe_hash"] == "abc123" and t["git_rev"] == "deadbeef"
    assert t["method"] is None and t["device"] == "cpu" and t["total_steps"] == 1000


def test_get_missing_run(store):
    new_run(store)
    for ref in ("nope", 999, "999"):
        with pytest.raises(StoreError) as ei:
            store.get_run(ref)
        assert one_line_store_error(ei) == f"no run '{ref}'; see `ebtl list runs`"


def test_duplicate_name_and_unique_name(store):
    assert store.unique_name("run") == "run"
    new_run(store, "run")
    with pytest.raises(StoreError) as ei:
        new_run(store, "run")
    msg = one_line_store_error(ei)
    assert "already exists" in msg and "run-2" in msg
    assert store.unique_name("run") == "run-2"
    new_run(store, "run-2")
    new_run(store, "run-3")
    assert store.unique_name("run") == "run-4"
    assert store.unique_name("other") == "other"
    # LIKE wildcards in the base are taken literally
    new_run(store, "a_b")
    assert store.unique_name("a%") == "a%"


def test_bad_run_arguments(store):
    with pytest.raises(StoreError):
        new_run(store, "x", kind="student")
    with pytest.raises(StoreError):
        new_run(store, "123")
    with pytest.raises(StoreError) as ei:
        new_run(store, "s", kind="transfer", teacher_run_id=42)
    assert "42" in one_line_store_error(ei)


def test_status_transitions_and_heartbeat(store):
    run_id = new_run(store)
    store.set_status(run_id, "running")
    r = store.get_run(run_id)
    assert r["status"] == "running" and r["started_at"] is not None and r["finished_at"] is None
    assert r["started_at"] >= r["created_at"]
    store.heartbeat(run_id, 512)
    r2 = store.get_run(run_id)
    assert r2["current_step"] == 512 and r2["heartbeat_at"] >= r["started_at"]
    store.set_status(run_id, "failed", error="RuntimeError: boom")
    r3 = store.get_run(run_id)
    assert r3["status"] == "failed" and r3["error"] == "RuntimeError: boom"
    assert r3["finished_at"] >= r3["started_at"]
    # resuming: running again clears finished_at and error
    store.set_status(run_id, "running")
    r4 = store.get_run(run_id)
    assert r4["finished_at"] is None and r4["error"] is None and r4["started_at"] >= r3["started_at"]
    for status in ("interrupted", "finished"):
        store.set_status(run_id, status)
        r5 = store.get_run(run_id)
        assert r5["status"] == status and r5["finished_at"] is not None
    with pytest.raises(StoreError):
        store.set_status(run_id, "done")
    with pytest.raises(StoreError):
        store.set_status(12345, "running")
    with pytest.raises(StoreError):
        store.heartbeat(12345, 1)


def test_owner_pid_and_host_are_recorded(store):
    import socket

    run_id = new_run(store)
    r = store.get_run(run_id)  # the creator owns a created run
    assert r["pid"] == os.getpid() and r["host"] == socket.gethostname()
    with store.engine.begin() as conn:
        conn.execute(sa.update(models.runs).values(pid=None, host=None))
    store.set_status(run_id, "running")
    r = store.get_run(run_id)
    assert r["pid"] == os.getpid() and r["host"] == socket.gethostname()
    with store.engine.begin() as conn:
        conn.execute(sa.update(models.runs).values(pid=None, host=None))
    store.heartbeat(run_id, 10)
    r = store.get_run(run_id)
    assert r["pid"] == os.getpid() and r["host"] == socket.gethostname()


def test_quantile_and_tau_round_trip_including_minus_inf(store):
    a = new_run(store, "a", kind="transfer", method="ebtl")
    b = new_run(store, "b", kind="transfer", method="ebtl")
    store.update_run(a, quantile=np.float32(0.8), tau=np.float64(12.25))
    store.update_run(b, quantile=-1, tau=float("-inf"))
    ra, rb = store.get_run(a), store.get_run(b)
    assert ra["quantile"] == pytest.approx(0.8) and ra["tau"] == 12.25
    assert rb["quantile"] == -1.0 and rb["tau"] == float("-inf")
    df = store.list_runs(kind="transfer")
    assert df["tau"].tolist() == [12.25, float("-inf")]
    store.update_run(a, tau=float("nan"))
    assert store.get_run(a)["tau"] is None


def test_ood_scores_round_trip(store):
    run_id = new_run(store)
    empty = store.ood_scores(run_id)
    assert empty.empty and list(empty.columns) == ["idx", "phi", "familiar"]
    rng = np.random.default_rng(1)
    phi = rng.normal(5, 1, 300).astype(np.float32)
    familiar = rng.random(300) < 0.3
    assert store.add_ood_scores(run_id, phi, familiar) == 300
    df = store.ood_scores(run_id)
    assert list(df.columns) == ["idx", "phi", "familiar"]
    assert df["idx"].tolist() == list(range(300)) and df["familiar"].dtype == bool
    assert np.array_equal(df["phi"].to_numpy(), phi.astype(np.float64))
    assert np.array_equal(df["familiar"].to_numpy(), familiar)
    store.add_ood_scores(run_id, [1.0, 2.0], [True, False])  # replaces
    assert store.ood_scores(run_id)["familiar"].tolist() == [True, False]
    with pytest.raises(StoreError):
        store.add_ood_scores(run_id, [1.0, 2.0], [True])
    with pytest.raises(StoreError):
        store.add_ood_scores(run_id, [np.nan], [True])
    with pytest.raises(StoreError):
        store.add_ood_scores(4242, [1.0], [True])
    store.truncate_after(run_id, -1)  # like energy_scores: a run's final record, kept by truncate_after
    assert len(store.ood_scores(run_id)) == 2
    store.delete_run(run_id)
    assert store.ood_scores(run_id).empty


def test_update_and_delete_run(store):
    tid = new_run(store, "t")
    sid = new_run(store, "s", kind="transfer", method="aa", teacher_run_id=tid)
    store.update_run(sid, command="ebtl transfer --resume", total_steps=2000)
    assert store.get_run(sid)["total_steps"] == 2000
    with pytest.raises(StoreError):
        store.update_run(sid, name="renamed")
    store.add_steps(sid, make_batch(16, 0))
    store.add_checkpoint(sid, 2, "/x.pt", "0" * 64)
    with pytest.raises(StoreError):
        store.delete_run(tid)
    assert store.delete_run("s") == sid
    assert store.steps(sid).empty and store.checkpoints(sid).empty
    store.delete_run(tid)
    assert store.list_runs().empty


def test_list_runs_filters(store):
    t = new_run(store, "teacher-alt", recipe_path="recipes/minigrid/alt_goal/teacher.yaml")
    new_run(store, "teacher-locked", env="minigrid/locked_room/source", recipe_path="recipes/minigrid/locked_room/teacher.yaml")
    for method in ("ebtl", "aa"):
        new_run(
            store,
            f"{method}-alt",
            kind="transfer",
            method=method,
            env="minigrid/alt_goal/target",
            teacher_run_id=t,
            recipe_path="recipes/minigrid/alt_goal/transfer.yaml",
        )
    store.set_status(t, "finished")
    df = store.list_runs()
    assert list(df["name"]) == ["teacher-alt", "teacher-locked", "ebtl-alt", "aa-alt"]
    assert {"id", "kind", "name", "status", "method", "env", "seed", "created_at", "recipe_hash"} <= set(df.columns)
    assert isinstance(df["created_at"].dtype, pd.DatetimeTZDtype)
    assert list(store.list_runs(kind="teacher")["name"]) == ["teacher-alt", "teacher-locked"]
    assert list(store.list_runs(status="finished")["name"]) == ["teacher-alt"]
    assert list(store.list_runs(status=["created"])["name"]) == ["teacher-locked", "ebtl-alt", "aa-alt"]
    assert list(store.list_runs(method="aa")["name"]) == ["aa-alt"]
    assert list(store.list_runs(env="minigrid/alt_goal")["name"]) == ["teacher-alt", "ebtl-alt", "aa-alt"]
    assert list(store.list_runs(env="minigrid/alt_goal/target")["name"]) == ["ebtl-alt", "aa-alt"]
    assert list(store.list_runs(recipe="locked_room")["name"]) == ["teacher-locked"]
    assert list(store.list_runs(recipe="ebtl-")["name"]) == ["ebtl-alt"]  # name substring
    # with * ? or [ the text is a shell-style pattern over the whole name or recipe path, not a substring
    assert list(store.list_runs(recipe="*-alt")["name"]) == ["teacher-alt", "ebtl-alt", "aa-alt"]
    assert list(store.list_runs(recipe="[!t]*-alt")["name"]) == ["ebtl-alt", "aa-alt"]
    assert list(store.list_runs(recipe="teacher-*", kind="teacher")["name"]) == ["teacher-alt", "teacher-locked"]
    assert list(store.list_runs(recipe="*/locked_room/*.yaml")["name"]) == ["teacher-locked"]
    assert store.list_runs(recipe="alt").shape[0] == 3 and store.list_runs(recipe="alt*").empty
    assert store.list_runs(kind="transfer", method="none").empty


# --------------------------------------------------------------------------------------------------
# Per-run tables


def test_checkpoints_round_trip(store):
    run_id = new_run(store)
    assert store.latest_checkpoint(run_id) is None
    assert store.checkpoints(run_id).empty
    store.add_checkpoint(run_id, 100, Path("/ck/100.pt"), "a" * 64)
    store.add_checkpoint(run_id, 300, "/ck/300.pt", "c" * 64)
    store.add_checkpoint(run_id, 200, "/ck/200.pt", "b" * 64)
    latest = store.latest_checkpoint(run_id)
    assert latest["step"] == 300 and latest["path"] == "/ck/300.pt" and latest["sha256"] == "c" * 64
    assert latest["created_at"].tzinfo is not None
    store.add_checkpoint(run_id, 300, "/ck/300b.pt", "d" * 64)  # same step: replaced
    df = store.checkpoints(run_id)
    assert list(df["step"]) == [100, 200, 300] and df["path"].iloc[-1] == "/ck/300b.pt"
    with pytest.raises(StoreError):
        store.add_checkpoint(777, 1, "/x", "0")


def test_evaluations_round_trip(store):
    run_id = new_run(store)
    store.add_evaluation(run_id, 1000, episodes=10, mean_return=np.float32(0.5), std_return=0.1)
    store.add_evaluation(
        run_id, 2000, episodes=np.int64(10), mean_return=0.75, std_return=0.2, success_rate=0.9,
        extra={"returns": np.array([1.0, 0.5]), "n": np.int64(2)},
    )
    df = store.evaluations(run_id)
    assert list(df["step"]) == [1000, 2000] and list(df["episodes"]) == [10, 10]
    assert df["mean_return"].tolist() == [0.5, 0.75]
    assert np.isnan(df["success_rate"].iloc[0]) and df["success_rate"].iloc[1] == 0.9
    assert df["extra"].iloc[0] is None and df["extra"].iloc[1] == {"returns": [1.0, 0.5], "n": 2}


def test_episodes_round_trip(store):
    run_id = new_run(store)
    n = store.add_episodes(
        run_id,
        {
            "global_step": np.array([10, 12, 30]),
            "env_index": np.array([0, 3, 1]),
            "ret": np.array([0.9, 0.0, 0.7], dtype=np.float32),
            "length": np.array([11, 100, 25]),
            "success": np.array([1.0, np.nan, 1.0]),
            "extra": [{"room": 1}, None, {"room": 4}],
        },
    )
    assert n == 3
    df = store.episodes(run_id)
    assert list(df["global_step"]) == [10, 12, 30] and list(df["env_index"]) == [0, 3, 1]
    assert np.allclose(df["ret"], [0.9, 0.0, 0.7]) and list(df["length"]) == [11, 100, 25]
    assert df["success"].iloc[0] == 1.0 and np.isnan(df["success"].iloc[1])
    assert list(df["extra"]) == [{"room": 1}, None, {"room": 4}]
    # success and extra are optional
    store.add_episodes(run_id, {"global_step": [40], "env_index": [2], "ret": [1.0], "length": [5]})
    assert np.isnan(store.episodes(run_id)["success"].iloc[-1])
    assert store.add_episodes(run_id, {"global_step": [], "env_index": [], "ret": [], "length": []}) == 0
    with pytest.raises(StoreError):
        store.add_episodes(run_id, {"global_step": [1], "env_index": [0], "ret": [1.0]})  # no length


def test_metrics_round_trip(store):
    run_id = new_run(store)
    store.add_metrics(run_id, 256, {"loss/policy": 0.5, "loss/value": np.float32(1.5), "kl": float("nan")})
    store.add_metrics(run_id, 512, {"loss/policy": 0.25})
    df = store.metrics(run_id)
    assert list(zip(df["step"], df["name"])) == [(256, "kl"), (256, "loss/policy"), (256, "loss/value"), (512, "loss/policy")]
    assert np.isnan(df["value"].iloc[0]) and df["value"].iloc[1] == 0.5
    assert list(store.metrics(run_id, "loss/policy")["value"]) == [0.5, 0.25]
    assert store.add_metrics(run_id, 1, {}) == 0


def test_steps_round_trip_all_columns(store):
    run_id = new_run(store, kind="transfer", method="ebtl")
    cols = make_batch(64, 0, n_envs=8)
    assert store.add_steps(run_id, cols) == 64
    df = store.steps(run_id)
    assert list(df.columns) == ["global_step", "env_index", *[c for c in models.STEP_COLUMNS if c not in ("global_step", "env_index")]]
    assert len(df) == 64
    order = np.lexsort((cols["env_index"], cols["global_step"]))
    for name, value in cols.items():
        expected = np.broadcast_to(np.asarray(value), (64,))[order]
        got = df[name].to_numpy()
        if expected.dtype.kind == "f":
            assert np.allclose(got.astype(float), expected.astype(float)), name
        else:
            assert (got.astype(expected.dtype) == expected).all(), name
    assert df["done"].dtype == bool and df["action"].dtype == np.int64 and df["phi"].dtype == np.float64
    assert isinstance(df["guided"].dtype, pd.BooleanDtype)
    assert (df["tau"] == np.float32(9.5)).all()  # a 0-d value is broadcast
    # sizes that are not a multiple of the SQLite multi-row chunk (64 rows) round-trip too
    more = make_batch(100, 1000, n_envs=4)
    assert store.add_steps(run_id, more) == 100
    tail = store.steps(run_id, ["action", "phi"], start=1000)
    assert len(tail) == 100 and list(tail["action"]) == list(more["action"])
    assert np.allclose(tail["phi"], more["phi"])


def test_guidance_counts_in_the_database_match_the_summary_of_the_rows(store):
    """Store.guidance_counts (SQL) and guidance_summary (the rows) give one summary, NULLs included."""
    from ebtl_core.analysis.metrics import guidance_summary, guidance_summary_of_counts

    run_id = new_run(store)
    batch = make_batch(512, 0)
    familiar = batch["familiar"].astype(object)
    familiar[::7] = None                      # NULL familiar counts as unfamiliar
    store.add_steps(run_id, {**batch, "familiar": familiar})
    counts = store.guidance_counts(run_id)
    rows = store.steps(run_id, ["guided", "familiar"])
    assert counts["steps"] == counts["recorded"] == 512
    assert counts["guided"] == int(batch["guided"].sum()) and counts["correct"] + counts["incorrect"] == counts["guided"]
    assert guidance_summary_of_counts(counts) == guidance_summary(rows)
    other = new_run(store, "t2")
    store.add_steps(other, {**make_batch(16, 0), "guided": None})   # method none records no guided value
    summary = guidance_summary_of_counts(store.guidance_counts(other))
    assert summary["steps"] == 16 and summary["guided"] == 0 and np.isnan(summary["guided_fraction"])
    assert store.guidance_counts(9999) == dict.fromkeys(counts, 0)


def test_steps_missing_optional_columns_are_null(store):
    run_id = new_run(store)
    n = 6
    store.add_steps(
        run_id,
        {
            "global_step": np.repeat([0, 1, 2], 2),
            "env_index": np.tile([0, 1], 3),
            "episode_step": np.arange(n),
            "action": np.zeros(n, dtype=np.int64),
            "reward": np.zeros(n),
            "done": np.zeros(n, dtype=bool),
            "phi": np.array([1.0, np.nan, 2.0, 3.0, np.nan, 4.0]),  # NaN -> NULL
            "guided": None,  # None -> NULL
        },
    )
    df = store.steps(run_id)
    assert df["phi"].isna().tolist() == [False, True, False, False, True, False]
    for name in ("tau", "delta"):
        assert df[name].isna().all()
    for name in ("in_distribution", "guided", "familiar", "correct"):
        assert df[name].isna().all() and isinstance(df[name].dtype, pd.BooleanDtype)
    assert int((df["tau"].isna() & df["guided"].isna() & df["correct"].isna() & df["phi"].isna()).sum()) == 2
    # stored as NULL, not as zeros: the block holds no column for what was never given
    from ebtl_core.store import blocks
    with store.engine.connect() as conn:
        data = conn.execute(sa.select(models.step_blocks.c.data)).scalars().one()
    part = blocks.decode(bytes(data), ["tau", "guided", "phi"])
    assert part["tau"][1].all() and part["guided"][1].all() and part["phi"][1].sum() == 2


def test_steps_accept_torch_tensors_and_lists(store):
    torch = pytest.importorskip("torch")
    run_id = new_run(store)
    n = 8
    store.add_steps(
        run_id,
        {
            "global_step": torch.zeros(n, dtype=torch.long),
            "env_index": torch.arange(n),
            "episode_step": [3] * n,
            "action": torch.randint(0, 7, (n,)),
            "reward": torch.rand(n),
            "done": torch.zeros(n, dtype=torch.bool),
            "guided": torch.rand(n) < 0.5,
            "phi": torch.randn(n, dtype=torch.float64),
        },
    )
    df = store.steps(run_id)
    assert len(df) == n and list(df["env_index"]) == list(range(n)) and (df["episode_step"] == 3).all()
    assert not df["guided"].isna().any()


def test_steps_query_options(store):
    run_id = new_run(store)
    for i in range(4):
        store.add_steps(run_id, make_batch(16, i * 2))  # 2 env steps x 8 envs per batch
    assert len(store.steps(run_id)) == 64
    sub = store.steps(run_id, ["phi", "guided"], start=2, stop=6)
    assert list(sub.columns) == ["global_step", "env_index", "phi", "guided"]
    assert sub["global_step"].min() == 2 and sub["global_step"].max() == 5 and len(sub) == 32
    assert list(sub["global_step"]) == sorted(sub["global_step"])
    with pytest.raises(StoreError):
        store.steps(run_id, ["nope"])
    assert store.steps(new_run(store, "empty")).empty


def test_steps_bad_input_writes_nothing(store):
    run_id = new_run(store)
    good = make_batch(16, 0)
    with pytest.raises(StoreError) as ei:
        store.add_steps(run_id, {**good, "bogus": np.zeros(16)})
    assert "bogus" in one_line_store_error(ei)
    with pytest.raises(StoreError) as ei:
        store.add_steps(run_id, {k: v for k, v in good.items() if k != "done"})
    assert "done" in one_line_store_error(ei)
    with pytest.raises(StoreError):
        store.add_steps(run_id, {**good, "reward": np.zeros(15)})
    with pytest.raises(StoreError) as ei:
        store.add_steps(run_id, {**good, "action": np.zeros((16, 7))})  # one-hot actions
    assert "1-D" in one_line_store_error(ei)
    with pytest.raises(StoreError):
        store.add_steps(run_id, {**good, "reward": np.full(16, np.nan)})
    # a duplicate key inside one batch: the whole batch is rolled back
    dup = {k: (np.asarray(v).copy() if np.ndim(v) else v) for k, v in good.items()}
    dup["global_step"][-1] = dup["global_step"][0]
    dup["env_index"][-1] = dup["env_index"][0]
    with pytest.raises(StoreError) as ei:
        store.add_steps(run_id, dup)
    assert "nothing was written" in one_line_store_error(ei)
    assert store.steps(run_id).empty
    store.add_steps(run_id, good)
    with pytest.raises(StoreError):
        store.add_steps(run_id, good)  # the same rows again
    assert len(store.steps(run_id)) == 16
    with pytest.raises(StoreError) as ei:
        store.add_steps(4242, good)
    assert "4242" in one_line_store_error(ei)


def test_energy_scores_round_trip(store):
    run_id = new_run(store)
    assert store.energy_scores(run_id).shape == (0,)
    phi = np.random.default_rng(0).normal(10, 2, 5000).astype(np.float32)
    assert store.add_energy_scores(run_id, phi) == 5000
    got = store.energy_scores(run_id)
    assert got.dtype == np.float64 and np.array_equal(got, phi.astype(np.float64))
    store.add_energy_scores(run_id, np.array([1.0, 2.0]))  # replaces
    assert store.energy_scores(run_id).tolist() == [1.0, 2.0]


def test_truncate_after(store):
    run_id = new_run(store)
    for i in range(4):
        store.add_steps(run_id, make_batch(16, i * 2))  # global steps 0..7
    store.add_episodes(run_id, {"global_step": [1, 4, 7], "env_index": [0, 0, 0], "ret": [1.0, 1, 1], "length": [2, 3, 3]})
    for step in (2, 4, 6):
        store.add_evaluation(run_id, step, episodes=1, mean_return=1.0, std_return=0.0)
        store.add_metrics(run_id, step, {"loss": 1.0})
        store.add_checkpoint(run_id, step, f"/ck/{step}.pt", "0" * 64)
    store.heartbeat(run_id, 8)
    deleted = store.truncate_after(run_id, 4)
    assert deleted == {"steps": 32, "episodes": 2, "evaluations": 1, "metrics": 1, "checkpoints": 1}
    assert store.steps(run_id)["global_step"].max() == 3   # rows of env steps 0..3: the first 4 steps
    assert list(store.episodes(run_id)["global_step"]) == [1]
    assert list(store.evaluations(run_id)["step"]) == [2, 4]
    assert list(store.metrics(run_id)["step"]) == [2, 4]
    assert store.latest_checkpoint(run_id)["step"] == 4
    assert store.get_run(run_id)["current_step"] == 4
    # resuming writes the same global steps again without conflicts
    store.add_steps(run_id, make_batch(32, 4))  # global steps 4, 5, 6, 7
    assert len(store.steps(run_id)) == 32 + 32


# --------------------------------------------------------------------------------------------------
# Crash safety and concurrency (real processes)

_WRITER = textwrap.dedent(
    """
    import sys
    from ebtl_core.store import Store
    from ebtl_core.store.bench import make_batch
    db, name, batches = sys.argv[1], sys.argv[2], int(sys.argv[3])
    with Store.open(db) as s:
        run_id = s.get_run(name)["id"]
        for i in range(batches if batches > 0 else 10**9):
            s.add_steps(run_id, make_batch(512, i * 64))
            if i == 0:
                print("started", flush=True)
    """
)


def _spawn_writer(db_path: Path, name: str, batches: int) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(db_path), name, str(batches)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_killed_writer_leaves_only_whole_batches(db_path):
    with Store.open(str(db_path)) as s:
        run_id = new_run(s, "crash")
    proc = _spawn_writer(db_path, "crash", 0)
    try:
        assert proc.stdout.readline().strip() == "started", proc.stderr.read()
        time.sleep(0.3)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.communicate()
    with Store.open(str(db_path)) as s:
        n = len(s.steps(run_id, ["done"]))
    assert n > 0 and n % 512 == 0


def test_concurrent_writers_to_one_sqlite_file(db_path):
    with Store.open(str(db_path)) as s:
        ids = [new_run(s, f"w{i}") for i in range(2)]
    procs = [_spawn_writer(db_path, f"w{i}", 10) for i in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
    with Store.open(str(db_path)) as s:
        for run_id in ids:
            assert len(s.steps(run_id, ["done"])) == 10 * 512


def test_concurrent_first_open_of_a_fresh_file(db_path):
    code = "import sys; from ebtl_core.store import Store; Store.open(sys.argv[1]).close()"
    procs = [
        subprocess.Popen([sys.executable, "-c", code, str(db_path)], stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
    with Store.open(str(db_path)) as s:
        new_run(s)


def test_concurrent_wal_conversions_of_fresh_files_all_succeed(tmp_path):
    """SQLite runs no busy handler for PRAGMA journal_mode = WAL: eight connections converting one fresh
    file at once failed with 'database is locked' in ~5% of files (raw, on SQLite 3.40) until the
    conversion was retried. 100 files x 8 threads here; every file must end in WAL mode."""
    import sqlite3
    import threading

    from ebtl_core.store.engine import set_wal as _set_wal

    errors = []
    for i in range(100):
        path = tmp_path / f"{i}.db"
        barrier = threading.Barrier(8)

        def convert():
            conn = sqlite3.connect(path, timeout=30, isolation_level=None)
            try:
                barrier.wait()
                _set_wal(conn.cursor())
            except sqlite3.Error as err:
                errors.append(f"{path.name}: {err}")
            finally:
                conn.close()

        threads = [threading.Thread(target=convert) for _ in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        with sqlite3.connect(path) as conn:
            assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert errors == []


def test_alembic_command_line(tmp_path):
    """The documented developer workflow: alembic -c ebtl_core/store/migrations/alembic.ini -x db=URL ..."""
    from ebtl_core.store import DB_DIR

    from alembic.config import CommandLine, Config

    def alembic_main(argv):
        # alembic's Config binds sys.stdout as a default argument when alembic.config is first
        # imported; under CliRunner (other tests) that stream is closed later, so pass the live one.
        cl = CommandLine()
        options = cl.parser.parse_args(argv)
        toml, ini = cl._inis_from_config(options)
        cfg = Config(file_=ini, toml_file=toml, ini_section=options.name, cmd_opts=options, stdout=sys.stdout)
        cl.run_cmd(cfg, options)

    db = tmp_path / "cli.db"
    base = ["-c", str(DB_DIR / "alembic.ini"), "-x", f"db={db}"]
    root = logging.getLogger()
    saved = (root.level, list(root.handlers))
    try:
        for args in (["upgrade", "head"], ["check"], ["downgrade", "base"], ["upgrade", "head"]):
            alembic_main(argv=base + args)  # raises SystemExit on failure
    finally:  # alembic.ini's logging config must not leak into other tests
        root.setLevel(saved[0])
        root.handlers[:] = saved[1]
    with Store.open(str(db)) as s:  # already at head: nothing to do
        new_run(s)


# --------------------------------------------------------------------------------------------------
# Throughput (slow; run with -m slow)


@pytest.mark.slow
def test_add_steps_throughput(tmp_path, capsys):
    result = measure(str(tmp_path / "bench.db"), batches=200, rows=2048)
    with capsys.disabled():
        print(
            f"\nadd_steps {result['write_rows_per_s']:,.0f} rows/s ({result['ms_per_batch']:.2f} ms per 2048 rows); "
            f"steps() {result['read_rows_per_s']:,.0f} rows/s"
        )
    assert result["write_rows_per_s"] > 50_000
