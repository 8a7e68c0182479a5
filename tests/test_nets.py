"""Networks: model.arch towers (the paper's GridWorld net) beside grid_conv, and towers end to end
through the CLI: teacher, fine-tuning (frozen and unfrozen), kickstarting, EBTL, checkpoints."""
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn
from typer.testing import CliRunner

from ebtl_cli.main import app
from ebtl_core import checkpoints
from ebtl_core.errors import RecipeError, RunError
from ebtl_core.methods import FineTune, Teacher
from ebtl_core.methods.finetune import FineTuneConfig
from ebtl_core.nets import (ActorCritic, TowersActorCritic, build_actor_critic, masked_log_probs, tanh_saturation,
                             weights_mismatch)
from ebtl_core.recipe import load_recipe
from conftest import tiny

ROOT = Path(__file__).resolve().parents[1]
TEACHER = ROOT / "recipes/minigrid/alt_goal/teacher.yaml"
TRANSFER = ROOT / "recipes/minigrid/alt_goal/transfer.yaml"
TINY = tiny(768, checkpoint_every=512)
TOWERS = ["--set", "model.arch=towers"]
OBS = (9, 9, 3)   # the MiniGrid full-grid observation of the shipped recipes (room_size 3)


def n_params(module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_towers_parameter_count_is_the_papers_network():
    net = build_actor_critic("towers", OBS, 7)
    assert isinstance(net, TowersActorCritic) and net.arch == "towers"
    conv = 3 * 16 * 4 + 16 + 16 * 32 * 4 + 32 + 32 * 64 * 4 + 64       # one 16-32-64 2x2 conv stack
    assert conv == 10_544
    features = 64 * 2 * 2                                                # 9x9 -> 8x8 -> pool 4x4 -> 3x3 -> 2x2
    assert n_params(net) == 2 * conv + (features * 7 + 7) + (features + 1) == 23_144
    assert n_params(net.trunk) == 0
    assert n_params(net.policy_head) == conv + features * 7 + 7 and n_params(net.value_head) == conv + features + 1
    # on an 11x11 grid (room_size 4) the stack flattens to 64x3x3 = 576: the paper's "about 25.7K"
    assert n_params(build_actor_critic("towers", (11, 11, 3), 7)) == 25_704
    # the shared trunk with 64-wide tanh heads, for comparison
    assert n_params(build_actor_critic("grid_conv", OBS, 7)) == 43_960


def test_towers_forward_shapes_and_the_pieces_agree():
    torch.manual_seed(0)
    net = build_actor_critic("towers", OBS, 7)
    obs = torch.randint(0, 11, (5, *OBS), dtype=torch.uint8)
    logits, value = net(obs)
    assert logits.shape == (5, 7) and value.shape == (5,)
    # what the PPO loss composes (trunk -> "hidden" -> each head) is exactly forward / logits
    hidden = net.trunk(obs)
    assert hidden.shape == (5, 3, 9, 9) and hidden.dtype == torch.float32
    assert torch.equal(net.policy_head(hidden), logits) and torch.equal(net.value_head(hidden).squeeze(-1), value)
    assert torch.equal(net.logits(obs), logits)
    # the towers share nothing: the critic's gradient never reaches the actor's convs
    value.sum().backward()
    assert all(p.grad is None for p in net.policy_head.parameters())
    assert all(p.grad is not None for p in net.value_head.parameters())


def test_towers_masked_policy_gives_invalid_actions_no_mass():
    torch.manual_seed(1)
    net = build_actor_critic("towers", OBS, 7)
    obs = torch.randint(0, 11, (4, *OBS), dtype=torch.uint8)
    mask = torch.tensor([[True, True, False, False, False, False, False],
                         [True, True, True, False, False, False, False],
                         [True, True, True, True, False, False, False],
                         [True, True, True, False, False, True, False]])
    logp = masked_log_probs(net.logits(obs), mask)
    assert torch.isneginf(logp[~mask]).all() and torch.isfinite(logp[mask]).all()
    assert torch.allclose(logp.exp().sum(-1), torch.ones(4))


def test_towers_need_a_grid_observation():
    with pytest.raises(ValueError, match="towers.*needs an \\(H, W, C\\)"):
        build_actor_critic("towers", (182,), 6)
    with pytest.raises(ValueError, match="too small"):
        build_actor_critic("towers", (5, 5, 3), 7)


def test_towers_checkpoint_round_trip(tmp_path):
    torch.manual_seed(2)
    net = build_actor_critic("towers", OBS, 7)
    checkpoints.save(tmp_path / "c.pt", {"net": net.state_dict()})
    state = torch.load(tmp_path / "c.pt", weights_only=True)   # what checkpoints.load does after the sha256
    fresh = build_actor_critic("towers", OBS, 7)
    fresh.load_state_dict(state["net"])
    obs = torch.randint(0, 11, (3, *OBS), dtype=torch.uint8)
    for a, b in zip(net(obs), fresh(obs)):
        assert torch.equal(a, b)


def _teacher(net) -> Teacher:
    return Teacher(net, np.zeros(4), run_id=7)


def test_finetune_freezes_both_conv_towers_of_towers():
    torch.manual_seed(3)
    teacher = _teacher(build_actor_critic("towers", OBS, 7))
    student = build_actor_critic("towers", OBS, 7)
    FineTune(FineTuneConfig(), teacher, 10).init_student(student)
    for (name, p), q in zip(student.named_parameters(), teacher.net.parameters()):
        assert torch.equal(p, q), name
        assert p.requires_grad == (".out." in name), name   # only the two linear heads learn
    assert sum(p.numel() for p in student.parameters() if p.requires_grad) == 256 * 7 + 7 + 256 + 1
    unfrozen = build_actor_critic("towers", OBS, 7)
    FineTune(FineTuneConfig(freeze_trunk=False), teacher, 10).init_student(unfrozen)
    assert all(p.requires_grad for p in unfrozen.parameters())


def test_finetune_refuses_a_teacher_of_another_arch_in_one_line():
    teacher = _teacher(build_actor_critic("grid_conv", OBS, 7))
    with pytest.raises(RunError, match="teacher run 7.*model.arch grid_conv.*model.arch towers") as exc:
        FineTune(FineTuneConfig(), teacher, 10).init_student(build_actor_critic("towers", OBS, 7))
    assert "\n" not in str(exc.value)
    with pytest.raises(RunError, match=r"\(64, 256\) in the teacher but \(32, 256\) in the student"):
        FineTune(FineTuneConfig(), teacher, 10).init_student(build_actor_critic("grid_conv", OBS, 7, hidden=32))
    assert weights_mismatch(build_actor_critic("towers", OBS, 7), build_actor_critic("towers", OBS, 7)) is None


def test_finetune_refuses_to_freeze_a_net_with_no_trunk():
    def flat_net():
        return ActorCritic(nn.Flatten(), 9 * 9 * 3, 7)
    with pytest.raises(RecipeError, match="freeze_trunk.*no trunk to freeze; set it to false"):
        FineTune(FineTuneConfig(), _teacher(flat_net()), 10).init_student(flat_net())
    FineTune(FineTuneConfig(freeze_trunk=False), _teacher(flat_net()), 10).init_student(flat_net())


def test_arch_towers_is_a_recipe_value_and_changes_identity():
    plain = load_recipe(TRANSFER)
    towers = load_recipe(TRANSFER, ["model.arch=towers"])
    assert towers.model.arch == "towers" and towers.hash() != plain.hash()
    with pytest.raises(RecipeError, match="model.arch"):
        load_recipe(TRANSFER, ["model.arch=tower"])


# ---------------------------------------------------------------- end to end, tiny budgets

runner = CliRunner()


def ebtl(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    d = tmp_path_factory.mktemp("nets")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("EBTL_ARTIFACTS", str(d / "artifacts"))
        url = f"sqlite:///{d / 'nets.db'}"
        res = ebtl("teacher", "train", TEACHER, *TINY, *TOWERS, "--name", "towers-teacher", "--db", url)
        assert res.exit_code == 0, res.output
        yield url


def _net(db, name):
    from ebtl_core.store import Store
    with Store.open(db) as store:
        path = store.latest_checkpoint(store.get_run(name)["id"])["path"]
    return torch.load(path, weights_only=True)["net"]


@pytest.mark.parametrize("method", ["finetune", "ksrl", "ebtl"])
def test_towers_transfer_end_to_end(db, method):
    name = f"towers-{method}"
    res = ebtl("transfer", TRANSFER, "--method", method, "--teacher", "towers-teacher", *TINY, *TOWERS,
               "--name", name, "--db", db)
    assert res.exit_code == 0, res.output
    assert "finished" in res.output
    s = _net(db, name)
    assert any(k.startswith("policy_head.convs.") for k in s) and not any(k.startswith("trunk.") for k in s)


def test_towers_finetune_keeps_both_conv_towers_bit_identical(db):
    res = ebtl("transfer", TRANSFER, "--method", "finetune", "--teacher", "towers-teacher", *TINY, *TOWERS,
               "--name", "towers-ft-frozen", "--db", db)
    assert res.exit_code == 0, res.output
    s, t = _net(db, "towers-ft-frozen"), _net(db, "towers-teacher")
    convs = [k for k in s if ".convs." in k]
    heads = [k for k in s if ".out." in k]
    assert len(convs) == 12 and all(torch.equal(s[k], t[k]) for k in convs)
    assert any(not torch.equal(s[k], t[k]) for k in heads)   # the linear heads did learn
    res = ebtl("transfer", TRANSFER, "--method", "finetune", "--teacher", "towers-teacher", *TINY, *TOWERS,
               "--set", "transfer.finetune.freeze_trunk=false", "--name", "towers-ft-unfrozen", "--db", db)
    assert res.exit_code == 0, res.output
    u = _net(db, "towers-ft-unfrozen")
    assert any(not torch.equal(u[k], t[k]) for k in convs)


def test_finetune_with_a_teacher_of_another_arch_fails_in_one_line(db):
    res = ebtl("transfer", TRANSFER, "--method", "finetune", "--teacher", "towers-teacher", *TINY,
               "--set", "model.arch=grid_conv", "--name", "mismatch", "--db", db)
    assert res.exit_code != 0 and "Traceback" not in res.output, res.output
    assert "model.arch towers" in res.output and "model.arch grid_conv" in res.output
    # refused before any run row is written (no failed run left behind)
    from ebtl_core.store import Store
    with Store.open(db, readonly=True) as store:
        assert "mismatch" not in set(store.list_runs()["name"])
    # methods that only read the teacher's outputs do not care about its architecture
    res = ebtl("transfer", TRANSFER, "--method", "ksrl", "--teacher", "towers-teacher", *TINY,
               "--set", "model.arch=grid_conv", "--name", "ksrl-grid-student", "--db", db)
    assert res.exit_code == 0, res.output


def test_5x5_rooms_teacher_passes_the_teacher_envs_check(db):
    rooms5 = ["--set", "env.room_size=5"]
    res = ebtl("teacher", "train", TEACHER, *TINY, *TOWERS, *rooms5, "--name", "towers-teacher-r5", "--db", db)
    assert res.exit_code == 0, res.output
    res = ebtl("transfer", TRANSFER, "--method", "ebtl", "--teacher", "towers-teacher-r5", *TINY, *TOWERS, *rooms5,
               "--name", "towers-ebtl-r5", "--db", db)
    assert res.exit_code == 0, res.output
    assert _net(db, "towers-ebtl-r5")["policy_head.out.weight"].shape == (7, 64 * 4 * 4)   # 13x13 grid


@pytest.mark.parametrize("path", sorted((ROOT / "studies/ablations").glob("*.yaml")), ids=lambda p: p.stem)
def test_ablation_studies_plan_what_their_headers_say(path):
    import re
    from ebtl_core.studies import load_study
    study = load_study(path)
    header = re.search(r"(\d+) runs \((\d+) teachers? \+ (\d+) students\)", path.read_text())
    assert header, f"{path.name}: header lacks 'N runs (T teachers + S students)'"
    runs, teachers, students = map(int, header.groups())
    assert (len(study.items), len(study.teachers), len(study.items) - len(study.teachers)) == (runs, teachers, students)
    steps = sum(i.steps for i in study.items)
    assert f"~{steps / 1e6:.1f}M env steps" in path.read_text()
    for item in study.items:
        if item.kind == "transfer" and isinstance(item.teacher, type(item)):
            s, t = item.resolve(), item.teacher.resolve()
            assert s.model.arch == t.model.arch and s.env.room_size == t.env.room_size, item.name


def test_tanh_saturation_measures_a_policy_head_whose_logits_no_longer_depend_on_the_state():
    """A fresh head is far from saturation; a head pushed into saturation (what a large energy margin
    did to some teachers) is at 1.0 and its logits are the same on every state; towers: no tanh, NaN."""
    torch.manual_seed(0)
    obs = torch.randint(0, 6, (64, *OBS))
    net = build_actor_critic("grid_conv", OBS, 7)
    assert tanh_saturation(net, obs) < 0.05
    with torch.no_grad():
        net.policy_head[0].bias.copy_(torch.where(torch.arange(64) % 2 == 0, 50.0, -50.0))
    assert tanh_saturation(net, obs) == 1.0
    logits = net.logits(obs)
    assert torch.allclose(logits, logits[:1].expand_as(logits), atol=1e-5)
    half = build_actor_critic("grid_conv", OBS, 7)
    with torch.no_grad():
        half.policy_head[0].bias[:32] = 50.0                   # half of the units saturated, half not
    assert 0.45 < tanh_saturation(half, obs) < 0.6
    assert np.isnan(tanh_saturation(build_actor_critic("towers", OBS, 7), obs))
