"""End-to-end: what the CLI says to people (help, progress, summaries, hints, errors), on tiny budgets."""
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ebtl_cli.main import app

ROOT = Path(__file__).resolve().parents[1]
TEACHER = str(ROOT / "recipes/minigrid/alt_goal/teacher.yaml")
TRANSFER = str(ROOT / "recipes/minigrid/alt_goal/transfer.yaml")
TINY = ["--steps", "512", "--set", "train.eval_episodes=2", "--set", "train.eval_every=256"]

runner = CliRunner()


def ebtl(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    d = tmp_path_factory.mktemp("ebtl-ux")
    os.environ["EBTL_ARTIFACTS"] = str(d / "artifacts")
    url = f"sqlite:///{d / 'ux.db'}"
    res = ebtl("teacher", "train", TEACHER, *TINY, "--set", "train.checkpoint_every=256", "--name", "ux-teacher-s0",
               "--db", url)
    assert res.exit_code == 0, res.output
    yield url
    os.environ.pop("EBTL_ARTIFACTS", None)


def test_list_methods_needs_no_recipe():
    res = ebtl("transfer", "--list-methods")
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert [line.split()[0] for line in lines] == ["none", "aa", "finetune", "ksrl", "jsrl", "ebtl"]
    res = ebtl("transfer")   # without it a recipe is still required
    assert res.exit_code == 2 and "RECIPE" in res.output.upper()
