"""End-to-end on PostgreSQL through the real CLI: a tiny teacher, a tiny EBTL transfer from it, and a
transfer killed with SIGKILL after its first checkpoint, resumed, and compared row by row with an
uninterrupted run of the same recipe and seed.

Runs when EBTL_TEST_PG_URL names a PostgreSQL database (its public schema is WIPED); skipped otherwise,
failed instead when EBTL_REQUIRE_PG=1 (CI). The store-level tests run on PostgreSQL too, through the
backend fixtures of tests/test_store.py and tests/test_store_reliability.py.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from _pg import require_pg, wipe_postgres
from conftest import tiny

pytestmark = pytest.mark.postgres

ROOT = Path(__file__).resolve().parents[1]
TEACHER = str(ROOT / "recipes/minigrid/alt_goal/teacher.yaml")
TRANSFER = str(ROOT / "recipes/minigrid/alt_goal/transfer.yaml")
TINY = tiny(checkpoint_every=256)
# long enough (32 updates of 256 steps) that the kill lands well before the end
KILLED = ["--steps", "8192", "--set", "train.eval_episodes=4", "--set", "train.eval_every=2048",
          "--set", "train.checkpoint_every=256", "--seed", "3"]

runner = CliRunner()


def ebtl(*args):
    from ebtl_cli.main import app

    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def pg(tmp_path_factory):
    url = require_pg()
    wipe_postgres(url)
    art = tmp_path_factory.mktemp("pg-artifacts")
    saved = os.environ.get("EBTL_ARTIFACTS")
    os.environ["EBTL_ARTIFACTS"] = str(art)
    try:
        res = ebtl("teacher", "train", TEACHER, *TINY, "--name", "pg-teacher", "--db", url)
        assert res.exit_code == 0, res.output
        yield url, art
    finally:
        if saved is None:
            os.environ.pop("EBTL_ARTIFACTS", None)
        else:
            os.environ["EBTL_ARTIFACTS"] = saved


def test_teacher_on_postgresql(pg):
    from ebtl_core.store import Store

    url, art = pg
    res = ebtl("show", "run", "pg-teacher", "--format", "json", "--db", url)
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout)
    assert info["status"] == info["stored_status"] == "finished" and info["kind"] == "teacher"
    assert [c["step"] for c in info["checkpoints"]] == [256, 512]
    assert info["energy_scores"]["count"] > 0
    with Store.open(url, readonly=True) as store:
        for _, row in store.checkpoints(info["id"]).iterrows():
            path = store.verify_checkpoint(row)
            assert store.database_id in path.parts and path.is_relative_to(art)  # artifacts of this database
    res = ebtl("list", "runs", "--kind", "teacher", "--format", "json", "--db", url)
    assert res.exit_code == 0 and [r["name"] for r in json.loads(res.stdout)] == ["pg-teacher"]


def test_ebtl_transfer_on_postgresql(pg):
    from ebtl_core.store import Store

    url, _ = pg
    res = ebtl("transfer", TRANSFER, "--method", "ebtl", "--teacher", "pg-teacher", *TINY, "--name", "pg-ebtl",
               "--db", url)
    assert res.exit_code == 0, res.output
    with Store.open(url, readonly=True) as store:
        run = store.get_run("pg-ebtl")
        assert run["status"] == "finished" and run["method"] == "ebtl" and run["current_step"] == 512
        steps = store.steps(run["id"], ["phi", "tau", "guided"])
        assert len(steps) == 512 and steps["phi"].notna().all() and steps["tau"].notna().all()
        assert store.evaluations(run["id"])["step"].tolist() == [0, 256, 512]


def test_killed_transfer_resumes_to_the_same_rows(pg):
    from ebtl_core.store import Store

    url, _ = pg
    cmd = [sys.executable, "-m", "ebtl_cli.main", "transfer", TRANSFER, "--method", "ebtl", "--teacher", "pg-teacher",
           *KILLED, "--name", "pg-killed", "--db", url]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=os.environ.copy(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        with Store.open(url, readonly=True) as store:
            deadline = time.time() + 240
            checkpointed = False
            while time.time() < deadline and proc.poll() is None:
                runs = store.list_runs(recipe="pg-killed")
                if len(runs) and not store.checkpoints(int(runs["id"].iloc[0])).empty:
                    checkpointed = True
                    break
                time.sleep(0.05)
            assert checkpointed, f"no checkpoint appeared (exit {proc.poll()}): {proc.stderr.read().decode()[-2000:]}"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    with Store.open(url, readonly=True) as store:
        killed = store.get_run("pg-killed")
        assert killed["stored_status"] == "running" and killed["current_step"] < 8192
        assert killed["status"] == "stale"  # its process on this machine is gone
        assert store.live_owner(killed) is None

    res = ebtl("resume", "pg-killed", "--db", url)
    assert res.exit_code == 0, res.output
    res = ebtl("transfer", TRANSFER, "--method", "ebtl", "--teacher", "pg-teacher", *KILLED, "--name", "pg-whole",
               "--db", url)
    assert res.exit_code == 0, res.output

    with Store.open(url, readonly=True) as store:
        cut, whole = store.get_run("pg-killed"), store.get_run("pg-whole")
        assert cut["status"] == whole["status"] == "finished"
        assert cut["current_step"] == whole["current_step"] == 8192
        a, b = store.steps(cut["id"]), store.steps(whole["id"])
        assert len(a) == len(b) == 8192
        assert a.equals(b), "resumed step rows differ from the uninterrupted run's"
        ea, eb = store.evaluations(cut["id"]), store.evaluations(whole["id"])
        assert ea["step"].tolist() == eb["step"].tolist() == [0, 2048, 4096, 6144, 8192]
        assert ea["mean_return"].tolist() == eb["mean_return"].tolist()
        ka, kb = store.episodes(cut["id"]), store.episodes(whole["id"])
        cols = ["global_step", "env_index", "ret", "length", "success"]
        assert ka[cols].equals(kb[cols])
        for _, row in store.checkpoints(cut["id"]).iterrows():
            store.verify_checkpoint(row)


def test_a_database_copied_on_the_server_gets_its_own_id_and_artifacts(tmp_path, monkeypatch):
    """CREATE DATABASE ... TEMPLATE keeps the database id inside; the copy's first writing open sees
    another database (its oid) while the original still exists, and re-keys itself, as a SQLite file
    copied with cp does (tests/test_hardening.py); the original keeps its id."""
    import sqlalchemy as sa
    from sqlalchemy.engine import make_url

    from ebtl_core.store import Store
    url = require_pg()
    wipe_postgres(url)
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    res = ebtl("teacher", "train", TEACHER, *TINY, "--name", "T", "--db", url)
    assert res.exit_code == 0, res.output
    with Store.open(url) as store:
        original_id = store.database_id
    copy_url = make_url(url).set(database=make_url(url).database + "_copy").render_as_string(hide_password=False)
    admin = sa.create_engine(make_url(url).set(database="postgres"), isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.exec_driver_sql(f'DROP DATABASE IF EXISTS "{make_url(copy_url).database}"')
            conn.exec_driver_sql(f'CREATE DATABASE "{make_url(copy_url).database}" TEMPLATE "{make_url(url).database}"')
        res = ebtl("transfer", TRANSFER, "--method", "ebtl", "--teacher", "T", *TINY, "--name", "S", "--db", copy_url)
        assert res.exit_code == 0, res.output
        assert "is a copy of" in res.output and "an id of its own" in res.output
        with Store.open(copy_url) as copy, Store.open(url) as original:
            assert original.database_id == original_id != copy.database_id
            for row in copy.checkpoints(copy.get_run("T")["id"]).to_dict("records"):
                assert str(copy.artifacts_dir) in str(copy.verify_checkpoint(row))   # the teacher's files, linked
        res = ebtl("transfer", TRANSFER, "--method", "none", *TINY, "--name", "S2", "--db", url)
        assert res.exit_code == 0 and "is a copy of" not in res.output, res.output
    finally:
        with admin.connect() as conn:
            conn.exec_driver_sql(f'DROP DATABASE IF EXISTS "{make_url(copy_url).database}" WITH (FORCE)')
        admin.dispose()
