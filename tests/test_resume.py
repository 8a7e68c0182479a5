"""A run killed mid-way leaves the database consistent, and resuming it gives the same numbers as
a run that was never interrupted."""
from pathlib import Path

import pytest

from ebtl_core.recipe import load_recipe
from ebtl_core.runner import Runner
from ebtl_core.runs import create_run
from ebtl_core.store import Store

ROOT = Path(__file__).resolve().parents[1]
OVERRIDES = ["train.steps=1536", "train.checkpoint_every=512", "train.eval_every=512", "train.eval_episodes=4"]


class Boom(KeyboardInterrupt):
    pass


def test_interrupted_run_resumes_to_identical_results(tmp_path):
    recipe = load_recipe(ROOT / "recipes/minigrid/alt_goal/teacher.yaml", OVERRIDES)
    with Store.open(f"sqlite:///{tmp_path / 'r.db'}") as store:
        full = create_run(store, recipe, name="full", recipe_path=None, command=None)
        Runner(recipe, store, full, tmp_path / "art").run()

        cut = create_run(store, recipe, name="cut", recipe_path=None, command=None)

        def kill_at_768(progress):
            if progress.step == 768:
                raise Boom  # as if the process died between two checkpoints

        with pytest.raises(KeyboardInterrupt):
            Runner(recipe, store, cut, tmp_path / "art", on_progress=kill_at_768).run()
        assert store.get_run(cut)["status"] == "interrupted"
        assert store.steps(cut)["global_step"].max() >= 512  # rows past the checkpoint exist ...
        Runner(recipe, store, cut, tmp_path / "art").run(resume=True)
        assert store.get_run(cut)["status"] == "finished"

        a, b = store.steps(full), store.steps(cut)
        assert len(a) == len(b) == 1536                      # ... and were replaced, not duplicated
        cols = ["global_step", "env_index", "action", "reward", "done", "phi"]
        assert a[cols].reset_index(drop=True).equals(b[cols].reset_index(drop=True))
        ea, eb = store.evaluations(full), store.evaluations(cut)
        assert ea["step"].tolist() == eb["step"].tolist() == [0, 512, 1024, 1536]
        assert ea["mean_return"].tolist() == eb["mean_return"].tolist()
        assert list(store.energy_scores(full)) == pytest.approx(list(store.energy_scores(cut)))
        assert store.checkpoints(cut)["step"].tolist() == [512, 1024, 1536]
        # each stretch of training recorded where it ran: the first start and the resume from 512
        assert [(s["idx"], s["start_step"]) for s in store.segments(cut)] == [(0, 0), (1, 512)]
        assert [s["start_step"] for s in store.segments(full)] == [0]


def test_a_signal_stops_the_cli_cleanly(tmp_path):
    """SIGTERM/Ctrl-C: the run stops at an update boundary, checkpoints there and is marked interrupted."""
    import os
    import signal
    import subprocess
    import sys
    import time

    db = f"sqlite:///{tmp_path / 'sig.db'}"
    env = {**os.environ, "EBTL_ARTIFACTS": str(tmp_path / "art")}
    proc = subprocess.Popen([sys.executable, "-m", "ebtl_cli.main", "teacher", "train",
                             str(ROOT / "recipes/minigrid/alt_goal/teacher.yaml"), "--steps", "1000000",
                             "--name", "sig", "--db", db], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            time.sleep(0.5)
            with Store.open(db) as store:
                try:
                    if (store.get_run("sig")["current_step"] or 0) > 0:
                        break
                except Exception:
                    pass
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, err.decode()
    assert b"Traceback" not in err
    assert b"is marked 'interrupted'; continue with `ebtl resume" in err and b"interrupted: run " in err  # names the run
    with Store.open(db) as store:
        run = store.get_run("sig")
        assert run["status"] == "interrupted"
        assert store.latest_checkpoint(run["id"])["step"] == run["current_step"] > 0
