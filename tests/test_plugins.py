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


LINE_PLUGIN = '''
"""An env family from outside the package, one file: a corridor of ``length`` cells; the agent steps
left or right (or waits) to the goal at one end. Source: the goal is at the right end; target: at
either end, drawn per episode (familiar: the goal on the right, as in the source). It brings its own
network, ``line_mlp``, and says what reports show of its runs."""
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ebtl_core.envs import EnvFamily


class LineConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    family: Literal["line"] = "line"
    variant: Literal["source", "target"] = "source"
    num_envs: int = Field(8, ge=1)
    length: int = Field(5, ge=3, le=20)
    max_steps: int = Field(20, ge=1)


class LineBatched:
    def __init__(self, config, seed):
        self.config, self.num_envs, self.num_actions = config, config.num_envs, 3
        self.obs_shape, self.obs_dtype = (config.length + 2,), np.dtype(np.float32)
        self.rng = np.random.default_rng(seed)
        n = self.num_envs
        self.pos, self.goal, self.t = np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n, np.int64)
        self.ret = np.zeros(n, np.float64)

    def _new(self, rows):
        end = self.config.length - 1
        left = self.rng.random(len(rows)) < 0.5 if self.config.variant == "target" else np.zeros(len(rows), bool)
        self.goal[rows] = np.where(left, 0, end)
        self.pos[rows], self.t[rows], self.ret[rows] = end // 2, 0, 0.0

    def _obs(self):
        n, length = self.num_envs, self.config.length
        obs = np.zeros((n, length + 2), np.float32)
        obs[np.arange(n), self.pos] = 1
        obs[np.arange(n), length + (self.goal == 0)] = 1
        return obs

    def _info(self):
        n = self.num_envs
        return {"action_mask": np.ones((n, 3), bool), "familiar": self.goal == self.config.length - 1,
                "episode_step": self.t.copy(), "agent_cell": np.stack([self.pos, np.zeros(n, np.int64)], 1),
                "agent_dir": np.zeros(n, np.int64)}

    def reset(self, seed=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._new(np.arange(self.num_envs))
        return self._obs(), self._info()

    def step(self, actions):
        a = np.asarray(actions).reshape(self.num_envs)
        self.pos = np.clip(self.pos + np.where(a == 0, -1, np.where(a == 1, 1, 0)), 0, self.config.length - 1)
        self.t += 1
        terminated = self.pos == self.goal
        truncated = ~terminated & (self.t >= self.config.max_steps)
        reward = terminated.astype(np.float32)
        self.ret += reward
        final = self._obs()
        episode = {"return": self.ret.astype(np.float32), "length": self.t.astype(np.float32),
                   "success": terminated.astype(np.float32)}
        done = np.flatnonzero(terminated | truncated)
        if done.size:
            self._new(done)
        info = {**self._info(), "final_obs": final, "success": terminated.copy(), "episode": episode}
        return self._obs(), reward, terminated, truncated, info

    def set_global_step(self, step):
        pass

    def close(self):
        pass

    def state_dict(self):
        return {"pos": self.pos.copy(), "goal": self.goal.copy(), "t": self.t.copy(), "ret": self.ret.copy(),
                "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state):
        self.pos, self.goal, self.t, self.ret = (np.array(state[k]) for k in ("pos", "goal", "t", "ret"))
        self.rng = np.random.default_rng()
        self.rng.bit_generator.state = state["rng"]


def line_mlp(obs_shape, num_actions, hidden, trunk_hidden):
    from ebtl_core.nets import ActorCritic, MLPTrunk   # torch only when a network is built
    trunk = MLPTrunk(obs_shape[0], (32,))
    return ActorCritic(trunk, trunk.features, num_actions, hidden)


FAMILY = EnvFamily(
    name="line", config=LineConfig, make_batched=LineBatched, episode_limit_field="max_steps",
    label=lambda c: f"line-{c.variant}" + ("" if c.length == 5 else f"-l{c.length}"),
    tasks={"line-source": {"variant": "source"}, "line-target": {"variant": "target"}},
    describe=lambda fields: f"a corridor, the goal at the right end{'' if fields['variant'] == 'source' else ' or the left'}",
    networks={"line_mlp": line_mlp}, default_arch="line_mlp",
    eval_labels={"mean_return": "return (1 at the goal)"}, grid_shape=lambda c: (1, c.length),
)
'''

LINE_TEACHER = """
kind: teacher
name: line-teacher
env: {family: line, variant: source, num_envs: 4, max_steps: 12}
ppo: {batch_size: 64, minibatch_size: 32, epochs: 2}
train: {steps: 512, eval_every: 256, eval_episodes: 4}
energy: {ood_env: {variant: target}, ood_episodes: 4}
"""

LINE_TRANSFER = """
kind: transfer
name: line
env: {family: line, variant: target, num_envs: 4, max_steps: 12}
model: {arch: line_mlp}   # the family's network by name (the teacher gets it as the family's default)
ppo: {batch_size: 64, minibatch_size: 32, epochs: 2}
train: {steps: 512, eval_every: 256, eval_episodes: 4}
transfer: {method: ebtl, teacher_envs: ['line-source*'], ebtl: {q: 0.2}}
"""


def test_an_env_family_from_outside_the_package_is_found_trained_recorded_listed_and_reported(tmp_path):
    """EBTL_PLUGINS names a module on PYTHONPATH that defines FAMILY: its tasks are listed, its recipes
    validate, a teacher and an EBTL student train on it with the network the family brings, every table
    records its rows (the family's familiar labels in the steps), and list / show / report read them."""
    import os
    import subprocess
    import sys
    (tmp_path / "line_family.py").write_text(LINE_PLUGIN)
    (tmp_path / "teacher.yaml").write_text(LINE_TEACHER)
    (tmp_path / "transfer.yaml").write_text(LINE_TRANSFER)
    env = {**os.environ, "EBTL_PLUGINS": "line_family", "PYTHONPATH": str(tmp_path), "EBTL_ARTIFACTS": str(tmp_path / "art")}
    db = f"sqlite:///{tmp_path / 'line.db'}"

    def ebtl(*args, code=0, environ=env):
        res = subprocess.run([sys.executable, "-m", "ebtl_cli.main", *map(str, args)], capture_output=True, text=True,
                             env=environ, cwd=tmp_path, timeout=600)
        assert res.returncode == code, res.stdout + res.stderr
        return res.stdout + res.stderr

    listed = ebtl("env", "list")
    assert "line-source" in listed and "line-target" in listed and "a corridor" in listed
    ebtl("teacher", "train", "teacher.yaml", "--name", "lt", "--db", db)
    ebtl("transfer", "transfer.yaml", "--teacher", "lt", "--name", "ls", "--db", db)
    assert "Traceback" not in ebtl("transfer", "transfer.yaml", "--teacher", "lt", "--set", "model.arch=line_mpl",
                                   "--db", db, code=1)
    from ebtl_core.store import Store
    with Store.open(db, readonly=True) as store:
        teacher, student = store.get_run("lt"), store.get_run("ls")
        steps = store.steps(student["id"], ["familiar", "guided", "phi", "cell_x"])
        assert teacher["env"] == "line-source" and student["env"] == "line-target"
        assert teacher["status"] == student["status"] == "finished" and "arch: line_mlp" in student["recipe_text"]
        assert len(steps) == 512 and steps["familiar"].notna().all() and steps["phi"].notna().all()
        assert steps["cell_x"].between(0, 4).all()
        assert len(store.evaluations(student["id"])) >= 2 and len(store.energy_scores(teacher["id"])) > 0
        assert len(store.ood_scores(teacher["id"])) > 0 and not store.episodes(student["id"]).empty
    runs = ebtl("list", "runs", "--env", "line-*", "--db", db)
    assert "lt" in runs and "ls" in runs and "line-target" in runs
    assert "line-target" in ebtl("show", "run", "ls", "--db", db)
    report = ebtl("report", "compare", "--run", "ls", "--db", db)
    assert "ebtl" in report and "Traceback" not in report
    # without the plugin the runs are still listed; a recipe of the family is refused in one line
    plain = {k: v for k, v in env.items() if k != "EBTL_PLUGINS"}
    assert "line-target" in ebtl("list", "runs", "--db", db, environ=plain)
    bad = ebtl("teacher", "train", "teacher.yaml", "--db", db, code=1, environ=plain)
    assert "unknown family 'line'" in bad and "Traceback" not in bad
