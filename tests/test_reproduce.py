"""`ebtl reproduce RUN`: a finished run trained again from its stored recipe (its teacher first) in a
scratch database, every recorded row compared. Same code, same machine: identical; a changed row in
the stored run is found and named; runs that cannot be compared are refused in one line."""
from pathlib import Path

import sqlalchemy as sa
from typer.testing import CliRunner

from ebtl_cli.main import app
from ebtl_core.store import Store
from conftest import tiny

ROOT = Path(__file__).resolve().parents[1]
MG = ROOT / "recipes/minigrid/alt_goal"
TINY = tiny(checkpoint_every=256, record_steps=True)
cli = CliRunner()


def _invoke(args, db, code=0):
    res = cli.invoke(app, [str(a) for a in args] + ["--db", f"sqlite:///{db}"])
    assert res.exit_code == code, res.output
    return res


def _change_one_reward(db, run_id, global_step, env_index, by):
    """Edit one stored step row in place."""
    import numpy as np
    from step_blocks_edit import edit_step_blocks

    def change(part):
        hit = (part["global_step"][0] == global_step) & (part["env_index"][0] == env_index)
        part["reward"][0][np.flatnonzero(hit)] += by
    engine = sa.create_engine(f"sqlite:///{db}")
    with engine.begin() as conn:
        edit_step_blocks(conn, change, run_id)
    engine.dispose()


def test_reproduce_retrains_teacher_and_student_and_finds_a_changed_row(tmp_path, monkeypatch):
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    db = tmp_path / "r.db"
    _invoke(["teacher", "train", MG / "teacher_energy.yaml", *TINY, "--set", "energy.ood_episodes=4",
             "--set", "energy.in_frames=300", "--name", "T"], db)
    _invoke(["transfer", MG / "transfer.yaml", "--method", "ebtl", "--teacher", "T", *TINY, "--name", "S"], db)

    res = _invoke(["reproduce", "S"], db)
    assert "reproduced: all 14 tables of 2 run(s) are identical" in res.output
    assert "same platform as every stored segment: expecting bit-identical rows" in res.output
    assert "retraining run 1 (T" in res.output and "retraining run 2 (S" in res.output
    with Store.open(f"sqlite:///{db}") as store:
        assert [r["name"] for r in store.list_runs().to_dict("records")] == ["T", "S"]  # nothing added to the source
        student = store.get_run("S")["id"]
        n_steps = len(store.steps(student))
    # the scratch database's checkpoints went with the scratch directory: only the source's directory is left
    assert len([d for d in (tmp_path / "art").iterdir() if d.is_dir()]) == 1

    _change_one_reward(db, student, global_step=8, env_index=3, by=1e-6)  # the smallest step
    res = _invoke(["reproduce", "S"], db, code=1)
    assert "differs: 1 of 14 tables are not identical" in res.output
    assert "reward differs in 1 rows" in res.output and f"{n_steps:,}" in res.output


def test_reproduce_refuses_what_it_cannot_compare(tmp_path, monkeypatch):
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    db = tmp_path / "r.db"
    res = _invoke(["reproduce", "nobody"], db, code=1)
    assert "error:" in res.output and "nobody" in res.output and "Traceback" not in res.output
    _invoke(["teacher", "train", MG / "teacher.yaml", *TINY, "--name", "T"], db)
    res = _invoke(["reproduce", "T", "--into", f"sqlite:///{db}"], db, code=1)  # into itself: names taken
    assert "already has a run named 'T'" in res.output and "--into" in res.output
    engine = sa.create_engine(f"sqlite:///{db}")
    with engine.begin() as conn:
        conn.execute(sa.text("UPDATE runs SET status = 'interrupted' WHERE name = 'T'"))
    engine.dispose()
    res = _invoke(["reproduce", "T"], db, code=1)
    assert "is interrupted, not finished" in res.output and "ebtl resume 1" in res.output


def test_reproduce_on_another_platform_reports_agreement(tmp_path, monkeypatch):
    """A run made with torch's default (non-vector) kernels, as on another CPU, then reproduced with this
    machine's own: bit identity is not promised, so reproduce says so before training and reports how far
    the two agree; a rerun that does not even record the same rows still fails."""
    import os
    import subprocess
    import sys
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    db = tmp_path / "r.db"
    for seed in (0, 1):  # two seeds: the AUC difference is shown beside their spread
        subprocess.run([sys.executable, "-m", "ebtl_cli.main", "teacher", "train", str(MG / "teacher.yaml"), *TINY,
                        "--seed", str(seed), "--name", f"T{seed}", "--db", f"sqlite:///{db}"], check=True,
                       capture_output=True, env={**os.environ, "ATEN_CPU_CAPABILITY": "default"})
    res = _invoke(["show", "run", "T0"], db)
    assert "where it trained" in res.output and "DEFAULT kernels" in res.output and "ATEN_CPU_CAPABILITY=default" in res.output

    res = _invoke(["reproduce", "T0"], db)
    assert "another platform than the stored run's" in res.output
    assert "cpu_capability: 'DEFAULT' ->" in res.output
    assert "ATEN_CPU_CAPABILITY=default ebtl reproduce ... forces it here" in res.output
    assert "T0: every action of 512 step rows equal" in res.output or "T0: actions equal up to global step" in res.output
    assert "over 2 seeds)" in res.output  # the AUC difference beside the configuration's seed spread
    assert "agrees as far as another platform allows" in res.output

    engine = sa.create_engine(f"sqlite:///{db}")
    with engine.begin() as conn:  # the stored run lost an evaluation: not platform noise
        conn.execute(sa.text("DELETE FROM evaluations WHERE step = 256 AND run_id = 1"))
    engine.dispose()
    res = _invoke(["reproduce", "T0"], db, code=1)
    assert "differs beyond platform noise" in res.output
