"""Nothing executed, nothing lost: regression tests for the defects found by trying to break ebtl
(checkpoints that run code, damaged checkpoints, wrong teachers, failures while a run is built)."""
import os
from pathlib import Path

import pytest
import sqlalchemy as sa
import torch
from typer.testing import CliRunner

from ebtl_cli.main import app
from ebtl_core.store import Store
from conftest import tiny

ROOT = Path(__file__).resolve().parents[1]
ALT_TEACHER = str(ROOT / "recipes/minigrid/alt_goal/teacher.yaml")
ALT_TRANSFER = str(ROOT / "recipes/minigrid/alt_goal/transfer.yaml")
LOCKED_TRANSFER = str(ROOT / "recipes/minigrid/locked_room/transfer.yaml")
TINY = tiny(768, eval_episodes=2, checkpoint_every=256)
runner = CliRunner()


def ebtl(*args):
    return runner.invoke(app, [str(a) for a in args])


class Payload:
    """What a crafted checkpoint would run on an unsafe load: it leaves a marker file."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    d = tmp_path_factory.mktemp("rel")
    url = f"sqlite:///{d / 'rel.db'}"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("EBTL_ARTIFACTS", str(d / "art"))
        res = ebtl("teacher", "train", ALT_TEACHER, *TINY, "--name", "alt-teacher", "--db", url)
        assert res.exit_code == 0, res.output
        yield url


def _point_checkpoint_at(url, run, step, path):
    from ebtl_core.store import sha256_file
    with Store.open(url) as store:
        rid = store.get_run(run)["id"]
        with store.engine.begin() as conn:
            conn.execute(sa.text("UPDATE checkpoints SET path = :p, sha256 = :s WHERE run_id = :r AND step = :st"),
                         {"p": str(path), "s": sha256_file(path), "r": rid, "st": step})


def _crafted(tmp_path) -> tuple[Path, Path]:
    marker = tmp_path / "executed"
    evil = tmp_path / "evil.pt"
    torch.save({"format": "ebtl-checkpoint-2", "net": Payload(marker)}, evil)
    return evil, marker


def test_a_crafted_teacher_checkpoint_is_refused_not_executed(db, tmp_path):
    res = ebtl("transfer", ALT_TRANSFER, "--method", "ebtl", "--teacher", "alt-teacher", *TINY, "--name", "before", "--db", db)
    assert res.exit_code == 0, res.output   # the real checkpoint loads
    with Store.open(db) as store:
        real = store.latest_checkpoint(store.get_run("alt-teacher")["id"])
    evil, marker = _crafted(tmp_path)
    _point_checkpoint_at(db, "alt-teacher", int(real["step"]), evil)
    try:
        res = ebtl("transfer", ALT_TRANSFER, "--method", "ebtl", "--teacher", "alt-teacher", *TINY, "--db", db)
        assert res.exit_code == 1 and "holds more than tensors" in res.output and "Traceback" not in res.output
        assert not marker.exists()
    finally:
        _point_checkpoint_at(db, "alt-teacher", int(real["step"]), Path(real["path"]))


def test_resume_refuses_a_crafted_checkpoint_and_falls_back_past_a_truncated_one(db, tmp_path, monkeypatch):
    monkeypatch.setenv("EBTL_ARTIFACTS", str(Path(db.removeprefix("sqlite:///")).parent / "art"))
    full = ebtl("transfer", ALT_TRANSFER, "--method", "ebtl", "--teacher", "alt-teacher", *TINY, "--name", "full", "--db", db)
    assert full.exit_code == 0, full.output
    with Store.open(db) as store:
        rid = store.get_run("full")["id"]
        ckpts = store.checkpoints(rid)
        reference = store.steps(rid)
        store.set_status(rid, "interrupted", error="test: pretend it was cut")
    assert ckpts["step"].tolist() == [256, 512, 768]
    # the newest checkpoint is truncated, the one before it crafted: resume goes back to step 256
    newest, middle = Path(ckpts["path"].iloc[2]), Path(ckpts["path"].iloc[1])
    newest.write_bytes(newest.read_bytes()[:100])
    _point_checkpoint_at(db, "full", 768, newest)
    evil, marker = _crafted(tmp_path)
    _point_checkpoint_at(db, "full", 512, evil)
    res = ebtl("resume", "full", "--db", db)
    assert res.exit_code == 0, res.output
    assert "cannot be read" in res.output and "holds more than tensors" in res.output
    assert not marker.exists()
    with Store.open(db) as store:
        again = store.steps(rid)
        assert store.get_run(rid)["status"] == "finished"
    cols = ["global_step", "env_index", "action", "reward", "phi", "guided"]
    assert reference[cols].equals(again[cols])   # resumed from 256: the same rows as the uninterrupted run


def test_a_teacher_of_another_task_is_refused_unless_allowed(db):
    res = ebtl("transfer", LOCKED_TRANSFER, "--method", "aa", "--teacher", "alt-teacher", *TINY, "--db", db)
    assert res.exit_code == 1 and "minigrid-alt_goal-source" in res.output and "--allow-teacher-mismatch" in res.output
    with Store.open(db) as store:
        assert "locked_room" not in " ".join(store.list_runs()["name"])   # refused before any row was written
    res = ebtl("transfer", LOCKED_TRANSFER, "--method", "aa", "--teacher", "alt-teacher", *TINY,
               "--allow-teacher-mismatch", "--name", "mismatch-ok", "--db", db)
    assert res.exit_code == 0, res.output


def test_a_failure_while_the_run_is_built_marks_it_failed_with_the_reason(db, monkeypatch):
    import ebtl_core.runner as runner_mod

    def no_memory(*a, **k):
        raise MemoryError("cannot allocate 4,000,000 env copies")
    monkeypatch.setattr(runner_mod, "make_env", no_memory)
    with pytest.raises(MemoryError):
        from ebtl_core import runs
        from ebtl_core.recipe import load_recipe
        with Store.open(db) as store:
            job = runs.new_teacher(store, load_recipe(ALT_TEACHER, ["train.steps=256"]), name="oom")
            job.run()
    with Store.open(db) as store:
        run = store.get_run("oom")
    assert run["status"] == "failed" and "MemoryError: cannot allocate" in run["error"]


def test_resume_refuses_a_live_run(db):
    import subprocess
    other = subprocess.Popen(["sleep", "60"])   # the live process that owns the run
    try:
        with Store.open(db) as store:
            rid = store.create_run(kind="teacher", name="live-one", env="minigrid-alt_goal-source", seed=0,
                                   recipe_text="kind: teacher", recipe_hash="h", total_steps=10)
            store.set_status(rid, "running")
            store.heartbeat(rid, 0)   # just now
            with store.engine.begin() as conn:
                conn.execute(sa.text("UPDATE runs SET pid = :p WHERE id = :r"), {"p": other.pid, "r": rid})
        res = ebtl("resume", "live-one", "--db", db)
        assert res.exit_code == 1 and f"pid {other.pid}" in res.output and "stop it first" in res.output
    finally:
        other.kill()


def _claim(url, rid, barrier, out):
    from ebtl_core.store import Store as S
    with S.open(url) as store:
        barrier.wait()
        out.put(store.claim_run(rid))


def test_only_one_of_several_processes_claims_an_unowned_run(tmp_path):
    import multiprocessing as mp
    url = f"sqlite:///{tmp_path / 'claim.db'}"
    with Store.open(url) as store:
        rid = store.create_run(kind="teacher", name="cut", env="minigrid-alt_goal-source", seed=0,
                               recipe_text="kind: teacher", recipe_hash="h", total_steps=10)
        store.set_status(rid, "interrupted", error="cut")
    ctx = mp.get_context("spawn")
    barrier, out = ctx.Barrier(4), ctx.Queue()
    procs = [ctx.Process(target=_claim, args=(url, rid, barrier, out)) for _ in range(4)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    wins = [out.get(timeout=10) for _ in procs]
    assert sorted(wins) == [False, False, False, True]   # two resumes of one run never both go ahead
