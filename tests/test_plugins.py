"""The two plugin points: a transfer method defined right here, and every registered env task."""
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from pydantic import Field
from typer.testing import CliRunner

from ebtl_cli.main import app
from ebtl_core.methods import Method, MethodConfig, methods
from conftest import TINY

ROOT = Path(__file__).resolve().parents[1]


class CoinConfig(MethodConfig):
    p: float = Field(0.5, ge=0, le=1, description="probability that the teacher acts")


class Coin(Method):
    """A method no project file knows: the teacher acts with probability p, in any state."""

    name = "test_coin"
    help = "test plugin: the teacher acts with probability p"
    needs_teacher = True
    Config = CoinConfig

    def teacher_acts(self, ctx):
        n = ctx.episode_step.shape[0]
        return torch.rand(n, generator=ctx.generator) < self.config.p, {}


def test_a_method_defined_in_a_test_module_runs_end_to_end(tmp_path, monkeypatch):
    assert "test_coin" in methods() and list(methods())[:6] == ["none", "aa", "finetune", "ksrl", "jsrl", "ebtl"]
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    db = f"sqlite:///{tmp_path / 'p.db'}"
    runner = CliRunner()
    res = runner.invoke(app, ["teacher", "train", str(ROOT / "recipes/minigrid/alt_goal/teacher.yaml"), *TINY,
                              "--name", "t", "--db", db])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["transfer", str(ROOT / "recipes/minigrid/alt_goal/transfer.yaml"), "--method", "test_coin",
                              "--teacher", "t", *TINY, "--set", "transfer.test_coin.p=0.25", "--name", "coin", "--db", db])
    assert res.exit_code == 0, res.output
    from ebtl_core.store import Store
    with Store.open(db) as store:
        run = store.get_run("coin")
        steps = store.steps(run["id"], ["guided"])
    assert run["method"] == "test_coin" and "test_coin:\n    p: 0.25" in run["recipe_text"]
    assert 0.15 < steps["guided"].astype(float).mean() < 0.35   # the plugin's own rule decided guidance
    bad = runner.invoke(app, ["transfer", str(ROOT / "recipes/minigrid/alt_goal/transfer.yaml"), "--method", "test_coin",
                              "--teacher", "t", *TINY, "--set", "transfer.test_coin.p=2", "--db", db])
    assert bad.exit_code == 1 and "'transfer.test_coin.p'" in bad.output


def test_every_task_is_registered_with_gymnasium_and_passes_the_checker():
    import ebtl_core.envs as envs
    names = list(envs.tasks())
    assert {"minigrid-alt_goal-target", "minigrid-locked_room-source", "overcooked-simple-OTF-fromO",
            "overcooked-ring-TF-onlyTF-fromOT"} <= set(names)
    for name in names:
        env = gym.make(envs.gym_id(name))
        check_env(env.unwrapped, skip_render_check=True)
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs) and "action_mask" in info
        env.close()


def test_one_name_per_env_for_labels_filters_and_gym_ids():
    from ebtl_core.envs import env_label, gym_id
    from ebtl_core.recipe import load_recipe
    r = load_recipe(ROOT / "recipes/minigrid/alt_goal/transfer.yaml")
    assert env_label(r.env) == "minigrid-alt_goal-target"
    assert gym.spec(gym_id(env_label(r.env))).kwargs == {"task": "alt_goal", "variant": "target"}
    oc = {p.stem: env_label(load_recipe(p).env) for p in (ROOT / "recipes/overcooked/simple").glob("[!_]*.yaml")}
    assert oc["recipe_1to3"] == "overcooked-simple-OTF-fromO" and oc["recipe_2to3"] == "overcooked-simple-OTF-fromOT"
    assert oc["teacher_o"] == "overcooked-simple-O"
    assert len({oc["recipe_1to3"], oc["recipe_2to3"], oc["layout_2to2"]}) == 3


def test_gymnasium_make_works_from_a_fresh_interpreter_with_the_module_prefix():
    import subprocess
    import sys
    code = ("import gymnasium as gym; e = gym.make('ebtl_core.envs:EBTL/overcooked-simple-O-v0'); "
            "o, i = e.reset(seed=1); print(o.shape)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "(182,)", out.stderr


def test_read_only_commands_import_no_torch(tmp_path):
    import subprocess
    import sys
    code = ("import sys; from typer.testing import CliRunner; from ebtl_cli.main import app; "
            f"r = CliRunner().invoke(app, ['list', 'runs', '--db', {str(tmp_path / 'none.db')!r}]); "
            "r2 = CliRunner().invoke(app, ['env', 'list']); "
            "print('torch' in sys.modules, r.exit_code, r2.exit_code)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.split() == ["False", "1", "0"], out.stdout + out.stderr


PLUGIN = '''
"""A transfer method from outside the package, one file: the teacher acts where a coin says so,
and the coin's draw is recorded in every step row (its own step field)."""
import torch
from pydantic import Field

from ebtl_core.methods import Method, MethodConfig


class CoinConfig(MethodConfig):
    p: float = Field(0.5, ge=0, le=1, description="probability that the teacher acts")


class OutsideCoin(Method):
    name = "outside_coin"
    help = "plugin: the teacher acts where a uniform draw is below p"
    order = 50
    needs_teacher = True
    Config = CoinConfig
    step_fields = {"coin_draw": "f"}

    def teacher_acts(self, ctx):
        u = torch.rand(ctx.episode_step.shape[0], generator=ctx.generator)
        return u < self.config.p, {"coin_draw": u}
'''


def test_a_method_from_outside_the_package_is_found_trained_recorded_and_reported(tmp_path):
    """EBTL_PLUGINS names a module on PYTHONPATH: the CLI finds its method, trains with it, stores its
    own step field as a column, and reports it; the store reads the field back without the plugin."""
    import os
    import subprocess
    import sys
    (tmp_path / "coin_plugin.py").write_text(PLUGIN)
    env = {**os.environ, "EBTL_PLUGINS": "coin_plugin", "PYTHONPATH": str(tmp_path), "EBTL_ARTIFACTS": str(tmp_path / "art")}
    db = f"sqlite:///{tmp_path / 'o.db'}"

    def ebtl(*args, code=0, environ=env):
        res = subprocess.run([sys.executable, "-m", "ebtl_cli.main", *map(str, args)], capture_output=True, text=True,
                             env=environ, cwd=tmp_path)
        assert res.returncode == code, res.stdout + res.stderr
        return res.stdout + res.stderr

    assert "outside_coin" in ebtl("transfer", "--list-methods")
    ebtl("teacher", "train", ROOT / "recipes/minigrid/alt_goal/teacher.yaml", *TINY, "--name", "t", "--db", db)
    ebtl("transfer", ROOT / "recipes/minigrid/alt_goal/transfer.yaml", "--method", "outside_coin", "--teacher", "t",
         *TINY, "--set", "transfer.outside_coin.p=0.3", "--name", "coin", "--db", db)
    from ebtl_core.store import Store
    with Store.open(db, readonly=True) as store:
        steps = store.steps(store.resolve_run("coin"), ["coin_draw", "guided"])
        assert "coin_draw" in store.steps(store.resolve_run("coin")).columns   # among all the run's columns
    assert len(steps) > 0 and steps["coin_draw"].between(0, 1).all()
    assert ((steps["coin_draw"] < 0.3) == steps["guided"].astype(bool)).all()  # the field is the rule's own draw
    out = ebtl("report", "compare", "--run", "coin", "--db", db)
    assert "outside_coin" in out
    bad = ebtl("transfer", "--list-methods", code=1, environ={**env, "EBTL_PLUGINS": "no_such_plugin"})
    assert "EBTL_PLUGINS names 'no_such_plugin'" in bad and "Traceback" not in bad
