"""End to end on Overcooked: a tiny teacher, then every transfer method, through the real CLI."""
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ebtl_cli.main import app
from conftest import tiny

ROOT = Path(__file__).resolve().parents[1]
TEACHER = str(ROOT / "recipes/overcooked/simple/teacher_o.yaml")
TRANSFER = str(ROOT / "recipes/overcooked/simple/recipe_1to3.yaml")
# 4 kitchens x 100 steps per update, 2 updates; evaluation episodes keep the 400-step length
TINY = tiny(800, overcooked=True, eval_episodes=2, eval_every=400)
runner = CliRunner()


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    d = tmp_path_factory.mktemp("oc")
    url = f"sqlite:///{d / 'oc.db'}"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("EBTL_ARTIFACTS", str(d / "art"))
        res = runner.invoke(app, ["teacher", "train", TEACHER, *TINY, "--name", "oc-teacher", "--db", url])
        assert res.exit_code == 0, res.output
        yield url


@pytest.mark.parametrize("method", ["none", "aa", "finetune", "ksrl", "jsrl", "ebtl"])
def test_every_method_runs_on_overcooked(db, method):
    res = runner.invoke(app, ["transfer", TRANSFER, "--method", method, "--teacher", "oc-teacher", *TINY,
                              "--name", f"oc-{method}", "--db", db])
    assert res.exit_code == 0, res.output
    from ebtl_core.store import Store
    with Store.open(db) as store:
        run = store.get_run(f"oc-{method}")
        steps = store.steps(run["id"], ["guided", "familiar", "phi"])
        evals = store.evaluations(run["id"])
    assert len(steps) == 800 and steps["phi"].notna().all()
    assert "sparse_return" in evals["extra"].iloc[-1] and "correct_deliveries" in evals["extra"].iloc[-1]
