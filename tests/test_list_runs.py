"""`list_runs(columns=...)`, `run_records`, and the light read-only path of `ebtl list runs`: it imports
neither torch nor alembic (nor pandas/numpy for the table), reads only the columns it shows, and finds
the schema revision with a plain query (benchmarks/list_runs.py times it on 1,000 runs)."""

from __future__ import annotations

import datetime as dt
import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import sqlalchemy as sa

from ebtl_core.store import Store, StoreError, make_engine, models
from ebtl_core.store import migrate as store_module

from _pg import BACKENDS, backend_url

ROOT = Path(__file__).resolve().parents[1]
SHOWN = ["id", "name", "kind", "method", "env", "seed", "status", "current_step", "total_steps", "created_at"]


@pytest.fixture(params=BACKENDS)
def store(request, tmp_path: Path):
    with Store.open(backend_url(request.param, tmp_path / "ebtl.db")) as s:
        yield s


def _runs(store: Store) -> dict[str, int]:
    ids = {}
    for i, (kind, method, env) in enumerate([("teacher", None, "minigrid-alt_goal-source"),
                                             ("transfer", "ebtl", "minigrid-alt_goal-target"),
                                             ("transfer", "aa", "minigrid-locked_room-target")]):
        ids[f"r{i}"] = store.create_run(kind=kind, name=f"r{i}", env=env, seed=i, recipe_text="x: 1\n" * 100,
                                        recipe_hash="h", total_steps=1000, method=method,
                                        recipe_path=f"recipes/{env}.yaml")
    store.set_status(ids["r0"], "finished")
    with store.engine.begin() as conn:  # r1: a run whose process died long ago reads as stale
        past = dt.datetime.now(dt.timezone.utc) - dt.timedelta(hours=1)
        conn.execute(sa.update(models.runs).where(models.runs.c.id == ids["r1"])
                     .values(status="running", heartbeat_at=past, started_at=past, created_at=past, pid=None))
    return ids


def test_list_runs_columns_returns_those_columns_in_that_order(store):
    _runs(store)
    full = store.list_runs()
    expected = [c.name for c in models.runs.columns]
    expected.insert(expected.index("status") + 1, "stored_status")
    assert list(full.columns) == expected  # no columns=: every column, as before

    df = store.list_runs(columns=SHOWN)
    assert list(df.columns) == SHOWN and list(df["name"]) == ["r0", "r1", "r2"]
    assert list(df["status"]) == ["finished", "stale", "created"]  # still the derived status
    pd.testing.assert_frame_equal(df, full[SHOWN])  # same values and dtypes as the full frame

    df = store.list_runs(columns=["stored_status", "name"], status="stale")
    assert list(df.columns) == ["stored_status", "name"] and df.to_dict("records") == [
        {"stored_status": "running", "name": "r1"}]
    # filters work on columns that are not returned
    assert list(store.list_runs(columns=["id"], recipe="*/minigrid-alt_goal-*")["id"]) == list(full["id"][:2])
    assert list(store.list_runs(columns=["seed"], env="*locked_room*", kind="transfer")["seed"]) == [2]
    assert list(store.list_runs(columns="name", method="aa")["name"]) == ["r2"]  # one name: a one-column frame
    empty = store.list_runs(columns=SHOWN, kind="transfer", status="failed")
    assert empty.empty and list(empty.columns) == SHOWN


def test_list_runs_columns_refuses_unknown_names(store):
    with pytest.raises(StoreError) as ei:
        store.list_runs(columns=["name", "bogus"])
    assert "unknown run column(s) bogus" in str(ei.value) and "recipe_text" in str(ei.value)


def test_run_records_are_list_runs_without_pandas(store):
    _runs(store)
    records = store.run_records(columns=SHOWN)
    assert [list(r) for r in records] == [SHOWN] * 3
    frame = store.list_runs(columns=SHOWN)
    for rec, row in zip(records, frame.to_dict("records")):
        assert rec == {k: (v.to_pydatetime() if isinstance(v, pd.Timestamp) else v) for k, v in row.items()}
    assert isinstance(records[0]["created_at"], dt.datetime) and records[0]["created_at"].tzinfo is not None
    assert [r["name"] for r in store.run_records(status=["stale", "finished"], columns=["name"])] == ["r0", "r1"]


def test_schema_revisions_are_read_without_alembic_as_alembic_reads_them(tmp_path):
    from alembic.runtime.migration import MigrationContext
    from alembic.script import ScriptDirectory

    script = ScriptDirectory.from_config(store_module.alembic_config())
    assert store_module.parse_versions(store_module.DB_DIR / "versions") == (
        script.get_current_head(), frozenset(r.revision for r in script.walk_revisions()))
    db = tmp_path / "r.db"
    engine = make_engine(f"sqlite:///{db}")
    with engine.connect() as conn:
        assert store_module.current_revisions(conn) == set()  # no alembic_version table yet
    engine.dispose()
    with Store.open(str(db)) as s:
        with s.engine.connect() as conn:
            assert store_module.current_revisions(conn) == set(MigrationContext.configure(conn).get_current_heads())
            assert store_module.current_revisions(conn) == {script.get_current_head()}


def test_parse_versions_leaves_branches_to_alembic(tmp_path):
    for rev, down in (("a", None), ("b", '"a"'), ("c", '"a"')):
        (tmp_path / f"{rev}.py").write_text(f'revision: str = "{rev}"\ndown_revision = {down}\n')
    assert store_module.parse_versions(tmp_path) is None  # two heads
    (tmp_path / "c.py").write_text('revision = "c"\ndown_revision: tuple = ("b",)\n')
    assert store_module.parse_versions(tmp_path) == ("c", frozenset("abc"))


def _imports(args: list[str], env: dict) -> tuple[subprocess.CompletedProcess, set[str]]:
    out = subprocess.run([sys.executable, "-X", "importtime", "-m", "ebtl_cli.main", *args], capture_output=True,
                         text=True, timeout=120, cwd=ROOT, env=env)
    names = {line.split("|")[-1].strip() for line in out.stderr.splitlines() if line.startswith("import time:")}
    return out, names


def test_list_runs_imports_neither_torch_nor_alembic(tmp_path):
    db = tmp_path / "k.db"
    with Store.open(str(db)) as s:
        _runs(s)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out, names = _imports(["list", "runs", "--db", str(db)], env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert [line.split()[1] for line in out.stdout.splitlines()[2:]] == ["r0", "r1", "r2"]
    assert "torch" not in names and "alembic" not in names, sorted(n for n in names if n.split(".")[0] in ("torch", "alembic"))
    # the table needs neither pandas nor numpy (~0.35 s of imports together)
    assert "pandas" not in names and "numpy" not in names
    out, names = _imports(["list", "runs", "--format", "json", "--db", str(db)], env)
    assert out.returncode == 0 and [r["name"] for r in json.loads(out.stdout)] == ["r0", "r1", "r2"]
    assert "torch" not in names and "alembic" not in names
