"""Evaluation runs the policy alone, on the training run's reward clock, with sampled or greedy
actions (``train.eval_actions``)."""
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn
from typer.testing import CliRunner

import ebtl_core.evaluation as evaluation
import ebtl_core.runner as runner_module
from ebtl_cli.main import app
from ebtl_core.envs import family_record, make_env
from ebtl_core.envs.overcooked import OvercookedConfig
from ebtl_core.envs.fourrooms import FourRoomsConfig
from ebtl_core.errors import RecipeError
from ebtl_core.nets import build_actor_critic
from ebtl_core.evaluation import act, evaluate
from ebtl_core.recipe import load_recipe
from ebtl_core.states import random_policy_states

ROOT = Path(__file__).resolve().parents[1]


def test_overcooked_evaluation_uses_the_shaping_clock():
    cfg = OvercookedConfig(layout="simple", ingredients=["onion"], recipes=["onion"], shaping_horizon=1000, num_envs=8)
    torch.manual_seed(0)
    net = build_actor_critic("mlp", (182,), 6)
    late = evaluate(net, cfg, episodes=8, seed=0, device=torch.device("cpu"), global_step=10_000)
    assert late["mean_return"] == late["extra"]["sparse_return"]   # shaping has decayed to 0
    early = evaluate(net, cfg, episodes=8, seed=0, device=torch.device("cpu"), global_step=0)
    assert early["mean_return"] >= early["extra"]["sparse_return"]
    # what the family declares its evaluations lie in (the curve bands are cut to it)
    bounds = family_record("overcooked").eval_bounds
    for key, (low, high) in bounds.items():
        assert low <= {**early, **early["extra"]}[key] <= high
    assert set(bounds) <= set(family_record("overcooked").eval_labels)


def test_minigrid_evaluation_reports_success_and_ood_states_carry_labels():
    cfg = FourRoomsConfig(task="alt_goal", variant="target")
    net = build_actor_critic("grid_conv", (9, 9, 3), 7)
    out = evaluate(net, cfg, episodes=4, seed=0, device=torch.device("cpu"))
    assert out["episodes"] == 4 and 0 <= out["success_rate"] <= 1
    assert family_record("minigrid").eval_bounds == {"mean_return": (0.0, 1.0)}   # one goal reward of at most 1
    states, familiar = random_policy_states(cfg, episodes=4, seed=0)
    assert len(states) == len(familiar) and states.shape[1:] == (9, 9, 3)
    assert 0 < familiar.mean() < 1   # goal in Room 1 for some episodes, Room 3 for others


# ---------------------------------------------------------------- train.eval_actions


class FixedLogits(nn.Module):
    """Every state gets the same logits: done (always masked) > forward (masked facing a wall) > right."""

    def __init__(self):
        super().__init__()
        self.row = torch.tensor([0.0, 1.0, 2.0, -1.0, -1.0, -1.0, 3.0])

    def forward(self, obs):
        return self.logits(obs), torch.zeros(obs.shape[0])

    def logits(self, obs):
        return self.row.expand(obs.shape[0], -1)


def recording_make_env(seen):
    """make_env whose env records (action mask, action) of every step."""
    def make(config, seed, num_envs=None):
        env = make_env(config, seed, num_envs)
        reset, step = env.reset, env.step

        def rec_reset(**kw):
            obs, info = reset(**kw)
            seen["mask"] = info["action_mask"].copy()
            return obs, info

        def rec_step(action):
            seen.setdefault("steps", []).append((seen["mask"], np.asarray(action).copy()))
            out = step(action)
            seen["mask"] = out[-1]["action_mask"].copy()
            return out
        env.reset, env.step = rec_reset, rec_step
        return env
    return make


def test_greedy_picks_the_argmax_among_valid_actions_and_draws_nothing():
    logits = torch.tensor([[5.0, 1.0, 2.0, 0.0], [0.0, 3.0, 3.0, 9.0], [1.0, 0.0, 0.0, 0.0]])
    mask = torch.tensor([[False, True, True, True], [True, True, True, False], [True, False, False, False]])
    gen = torch.Generator().manual_seed(0)
    before = gen.get_state()
    assert act(logits, mask, "greedy", gen).tolist() == [2, 1, 0]   # a tie goes to the lower index
    assert torch.equal(gen.get_state(), before)
    drawn = act(logits, mask, "sample", gen)
    assert not torch.equal(gen.get_state(), before) and mask[torch.arange(3), drawn].all()


def test_greedy_evaluation_acts_by_the_masked_argmax(monkeypatch):
    seen: dict = {}
    monkeypatch.setattr(evaluation, "make_env", recording_make_env(seen))
    cfg = FourRoomsConfig(task="alt_goal", variant="target", max_steps=20)
    evaluate(FixedLogits(), cfg, episodes=4, seed=0, device=torch.device("cpu"), actions="greedy")
    masks = np.stack([m for m, _ in seen["steps"]])
    actions = np.stack([a for _, a in seen["steps"]])
    expected = np.where(masks[..., 2], 2, 1)          # forward where valid, else right; never done
    assert (actions == expected).all()
    assert (~masks[..., 2]).any() and masks[..., 2].any()   # both cases happened


def test_greedy_evaluation_is_deterministic_and_needs_no_draws(monkeypatch):
    cfg = FourRoomsConfig(task="alt_goal", variant="target")
    torch.manual_seed(0)
    net = build_actor_critic("towers", (9, 9, 3), 7)
    kw = dict(episodes=6, seed=3, device=torch.device("cpu"))
    first = evaluate(net, cfg, actions="greedy", **kw)

    def no_draws(*a, **k):
        raise AssertionError("greedy evaluation drew an action")
    monkeypatch.setattr(evaluation, "sample", no_draws)
    assert evaluate(net, cfg, actions="greedy", **kw) == first
    with pytest.raises(AssertionError, match="drew"):
        evaluate(net, cfg, actions="sample", **kw)


class PrefersLeft(FixedLogits):
    """A second fixed policy: left (always valid) above everything."""

    def __init__(self):
        super().__init__()
        self.row = torch.tensor([9.0, 1.0, 2.0, -1.0, -1.0, -1.0, 3.0])


def test_combined_policy_evaluation_takes_the_teachers_action_where_the_guide_says(monkeypatch):
    """JSRL's curriculum is judged on the combined policy: the teacher's action in the first h steps
    of each episode (the guide's mask over episode steps), the policy's own after them."""
    seen: dict = {}
    monkeypatch.setattr(evaluation, "make_env", recording_make_env(seen))
    guide_saw = []

    def guide(episode_step):
        guide_saw.append(np.array(episode_step))
        return np.asarray(episode_step) < 3

    cfg = FourRoomsConfig(task="alt_goal", variant="target", max_steps=20)
    evaluate(FixedLogits(), cfg, episodes=4, seed=0, device=torch.device("cpu"), teacher=PrefersLeft(), guide=guide,
             actions="greedy")
    masks = np.stack([m for m, _ in seen["steps"]])
    actions = np.stack([a for _, a in seen["steps"]])
    ep = np.stack(guide_saw)
    assert ep.shape == actions.shape and (ep < 3).any() and (ep >= 3).any()
    student = np.where(masks[..., 2], 2, 1)
    assert (actions == np.where(ep < 3, 0, student)).all()


def test_sample_evaluation_is_the_default_and_unchanged():
    cfg = FourRoomsConfig(task="alt_goal", variant="target")
    torch.manual_seed(0)
    net = build_actor_critic("grid_conv", (9, 9, 3), 7)
    kw = dict(episodes=6, seed=3, device=torch.device("cpu"))
    assert evaluate(net, cfg, **kw) == evaluate(net, cfg, actions="sample", **kw)
    with pytest.raises(ValueError, match="sample, greedy"):
        evaluate(net, cfg, actions="argmax", **kw)


def test_eval_actions_is_a_recipe_key_that_keeps_identity_at_its_default():
    path = ROOT / "recipes/minigrid/alt_goal/transfer.yaml"
    plain = load_recipe(path)
    assert plain.train.eval_actions == "sample"
    assert load_recipe(path, ["train.eval_actions=sample"]).hash() == plain.hash()
    assert load_recipe(path, ["train.eval_actions=greedy"]).hash() != plain.hash()
    with pytest.raises(RecipeError, match="eval_actions"):
        load_recipe(path, ["train.eval_actions=argmax"])


def test_the_runner_evaluates_with_the_recipes_eval_actions(tmp_path, monkeypatch):
    used = []

    def spy(*args, **kwargs):
        used.append(kwargs.get("actions", "sample"))
        return evaluate(*args, **kwargs)
    monkeypatch.setattr(runner_module, "evaluate", spy)
    monkeypatch.setenv("EBTL_ARTIFACTS", str(tmp_path / "art"))
    url = f"sqlite:///{tmp_path / 'e.db'}"
    tiny = ["--steps", "256", "--set", "train.eval_episodes=2", "--set", "train.eval_every=256", "--db", url]
    cli = CliRunner()
    res = cli.invoke(app, ["teacher", "train", str(ROOT / "recipes/minigrid/alt_goal/teacher.yaml"), *tiny,
                           "--set", "train.eval_actions=greedy", "--name", "t"])
    assert res.exit_code == 0, res.output
    assert used == ["greedy", "greedy"]   # at step 0 and at the end
    used.clear()
    res = cli.invoke(app, ["transfer", str(ROOT / "recipes/minigrid/alt_goal/transfer.yaml"), "--method", "jsrl",
                           "--teacher", "t", *tiny, "--set", "train.eval_actions=greedy"])
    assert res.exit_code == 0, res.output
    assert used and set(used) == {"greedy"} and len(used) == 4   # student alone + JSRL's combined policy
    used.clear()
    res = cli.invoke(app, ["transfer", str(ROOT / "recipes/minigrid/alt_goal/transfer.yaml"), "--method", "none",
                           "--teacher", "t", *tiny])
    assert res.exit_code == 0, res.output
    assert used == ["sample", "sample"]
