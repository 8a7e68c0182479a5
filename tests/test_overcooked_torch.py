"""The Overcooked engine on torch tensors (``OvercookedTorch``, what training builds off the CPU): on
CPU tensors it must be the numpy engine step for step (observations, rewards, dones, infos, episode
statistics, and its state: buffers and generators) through deliveries, recipe-buffer refills, dishes
on counters, episode boundaries, shaping decay, resets and checkpoints; and a run trained with it
must record the numpy engine's rows."""
from pathlib import Path

import numpy as np
import pytest
import torch

from ebtl_core.envs import make_env
from ebtl_core.envs.overcooked import OvercookedBatched, OvercookedConfig
from ebtl_core.envs.overcooked.rules import _NCODE, EV_PICK_DISH
from ebtl_core.envs.overcooked import engine, torch_engine
from ebtl_core.envs.overcooked.torch_engine import OvercookedTorch
from test_env_on_device import _train
from test_overcooked import oracle_action
from test_population import assert_same_rows, rows

ROOT = Path(__file__).resolve().parents[1]
OC = ROOT / "recipes/overcooked/simple"
ALL3 = ["onion", "tomato", "fish"]


def _same_state(a: dict, b: dict, path="state") -> None:
    """Two ``state_dict``s equal in every array, number and generator state."""
    assert type(a) is type(b) or (isinstance(a, (int, float)) and isinstance(b, (int, float))), path
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _same_state(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _same_state(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and np.array_equal(a, b), path
    else:
        assert a == b, path


def _check_step(ref, out, t) -> None:
    for name, x, y in zip(("obs", "reward", "terminated", "truncated"), ref[:4], out[:4]):
        assert isinstance(y, torch.Tensor) and y.dtype == torch.from_numpy(np.asarray(x)).dtype, (t, name)
        assert np.array_equal(x, y.numpy()), (t, name)
    ri, oi = ref[4], out[4]
    for k in ("action_mask", "familiar", "episode_step", "agent_cell", "agent_dir"):
        assert np.array_equal(ri[k], oi[k].numpy()), (t, k)
    if ref[3].any():
        assert np.array_equal(ri["final_obs"], oi["final_obs"].numpy()), (t, "final_obs")
        assert ri["episode"].keys() == oi["episode"].keys()
        for k, v in ri["episode"].items():
            assert np.array_equal(v, oi["episode"][k].numpy()), (t, k)


@pytest.mark.parametrize("layout, cook_time", [("simple", 0), ("ring", 3)])
def test_the_torch_engine_is_the_numpy_engine_step_for_step(layout, cook_time, monkeypatch):
    """5 copies, 2,000 steps (20 episodes of 100): 4 copies cook (an oracle with 0-60% random
    actions), 1 acts at random; now and then a copy is handed a mixed soup (a wrong delivery) or
    finds a dish on a counter while its soup cooks (a useless dish), set on both engines. Soups are
    delivered, dishes dropped and taken; shaping decays to 0 midway. The recipe buffer holds 2
    draws here instead of 64, so it refills often, within episodes, across episode boundaries and
    the checkpoint. Mid-episode the torch engine's state is the numpy engine's and loads into
    both; a reseeding reset at the end."""
    cfg = OvercookedConfig(layout=layout, ingredients=ALL3, recipes=ALL3, source_recipes=["onion"], num_envs=5,
                           episode_length=100, cook_time=cook_time, shaping_horizon=5 * 1200)
    monkeypatch.setattr(engine, "_REC_BUF", 2)
    monkeypatch.setattr(torch_engine, "_REC_BUF", 2)
    ref, dev = OvercookedBatched(cfg, seed=7), OvercookedTorch(cfg, seed=7)
    assert isinstance(make_env(cfg, 7, device=torch.device("cpu")), OvercookedTorch)
    o_ref, i_ref = ref.reset()
    o_dev, i_dev = dev.reset()
    assert np.array_equal(o_ref, o_dev.numpy()) and np.array_equal(i_ref["familiar"], i_dev["familiar"].numpy())
    rng = np.random.default_rng(0)
    eps = [0.0, 0.05, 0.3, 0.6, 1.0]
    seen = {"dish_drops": 0, "dish_takes": 0, "useless_dish": 0, "right": 0, "wrong": 0, "refills": 0}
    reloaded = None
    for t in range(2000):
        if t % 300 == 50:  # a mixed soup in hand: the oracle serves it, a wrong delivery (set on both engines)
            force = {"held": (1, 1, 1)}
        elif t % 300 == 150:  # a dish on a counter while a soup cooks: the oracle's dish is a useless one
            st = ref.copy_state(t % 3)
            free = [c for c in ref.layout.counters if c not in st["stations"].values()]
            force = {"held": "nothing", "pot": (0, 0, 3), "dishes_on_counters": free[:1]}
        else:
            force = None
        if force:
            expected = ref.set_copy_state(t % 3, **force)
            for env in (dev, reloaded) if reloaded is not None else (dev,):
                assert np.array_equal(expected, env.set_copy_state(t % 3, **force).numpy())
        acts = np.array([rng.integers(0, 6) if rng.random() < e else oracle_action(ref, i) for i, e in enumerate(eps)])
        dishes, code = ref._n_dish.copy(), ref._code.copy()
        k = ref.layout.face[ref._pos, ref._facing, acts]
        ev = ref._t.event[ref._counter[ref._ar, k] * _NCODE + code]
        seen["useless_dish"] += int(((ev == EV_PICK_DISH) & (dishes > 0)).sum())
        ptr = ref._rec_ptr.copy()
        out_ref = ref.step(acts)
        seen["refills"] += int((ref._rec_ptr < ptr).sum())
        _check_step(out_ref, dev.step(torch.as_tensor(acts)), t)
        if reloaded is not None:
            _check_step(out_ref, reloaded.step(acts), t)
        seen["dish_drops"] += int((ref._n_dish > dishes).sum())
        seen["dish_takes"] += int((ref._n_dish < dishes).sum())
        if out_ref[3].any():
            seen["right"] += int(out_ref[4]["episode"]["correct_deliveries"].sum())
            seen["wrong"] += int(out_ref[4]["episode"]["wrong_deliveries"].sum())
        if t == 1037:  # mid-episode: the same state; it loads into either engine and goes on as the reference
            state = dev.state_dict()
            _same_state(ref.state_dict(), state)
            reloaded = OvercookedTorch(cfg, seed=123)
            reloaded.load_state_dict(ref.state_dict())
            numpy_again = OvercookedBatched(cfg, seed=5)
            numpy_again.load_state_dict(state)
            _same_state(ref.state_dict(), numpy_again.state_dict())
    _same_state(ref.state_dict(), dev.state_dict())
    assert seen["refills"] >= 20 and seen["right"] > 0 and seen["wrong"] > 0, seen
    assert seen["dish_drops"] > 0 and seen["dish_takes"] > 0 and seen["useless_dish"] > 0, seen
    o_ref, _ = ref.reset(seed=3)
    o_dev, _ = dev.reset(seed=3)
    assert np.array_equal(o_ref, o_dev.numpy())
    _same_state(ref.state_dict(), dev.state_dict())


def test_the_torch_engine_inspects_and_sets_copies_as_the_numpy_engine():
    cfg = OvercookedConfig(layout="simple", ingredients=ALL3, recipes=ALL3, num_envs=2, shaping_horizon=0)
    ref, dev = OvercookedBatched(cfg, seed=1), OvercookedTorch(cfg, seed=1)
    ref.reset(), dev.reset()
    spot = ref.copy_state(1)["agent"]
    a = ref.set_copy_state(1, held="dish", pot=(0, 3, 0), pot_timer=20, agent=spot)
    b = dev.set_copy_state(1, held="dish", pot=(0, 3, 0), pot_timer=20, agent=spot)
    assert np.array_equal(a, b.numpy()) and ref.copy_state(1) == dev.copy_state(1)
    assert np.array_equal(ref.observe()[0], dev.observe()[0].numpy())


def test_the_torch_engine_refuses_bad_actions_as_the_numpy_engine():
    cfg = OvercookedConfig(layout="simple", ingredients=ALL3, recipes=ALL3, num_envs=2, shaping_horizon=0)
    dev = OvercookedTorch(cfg, seed=1)
    with pytest.raises(RuntimeError, match="reset"):
        dev.step(torch.zeros(2, dtype=torch.int64))
    dev.reset()
    with pytest.raises(IndexError, match=r"actions must lie in \[0, 6\), got \[0, 6\]"):
        dev.step(torch.tensor([0, 6]))
    with pytest.raises(TypeError, match="integers"):
        dev.step(torch.tensor([0.0, 1.0]))


TINY_OC = ["train.steps=1600", "env.num_envs=4", "ppo.batch_size=400", "ppo.minibatch_size=200", "ppo.epochs=1",
           "train.eval_episodes=2", "train.eval_every=800", "train.checkpoint_every=800", "train.record_steps=true",
           "env.episode_length=50"]


def test_an_overcooked_teacher_and_transfer_on_device_record_the_numpy_engines_rows(tmp_path):
    """The energy teacher (phi of its own states recorded, the energy loss) and an EBTL student,
    each trained with the env on CPU tensors and on numpy: the same rows; the student also stopped
    and resumed on the device."""
    from ebtl_core.store import Store
    store = Store.open(f"sqlite:///{tmp_path / 'd.db'}")
    extra = ["energy.ood_episodes=2"]
    host = _train(store, tmp_path, OC / "teacher_o_energy.yaml", TINY_OC + extra, False, "teacher")
    dev = _train(store, tmp_path, OC / "teacher_o_energy.yaml", TINY_OC + extra, True, "teacher-dev")
    a = rows(store, host)
    assert len(a["steps"]) == 1600 and a["steps"]["done"].sum() == 1600 // 50
    assert_same_rows(a, rows(store, dev))
    over = TINY_OC + ["transfer.method=ebtl"]
    s_host = _train(store, tmp_path, OC / "recipe_1to3.yaml", over, False, "host", teacher="teacher")
    s_dev = _train(store, tmp_path, OC / "recipe_1to3.yaml", over, True, "dev", teacher="teacher")
    resumed = _train(store, tmp_path, OC / "recipe_1to3.yaml", over, True, "resumed", teacher="teacher", stop_at=800)
    b = rows(store, s_host)
    assert b["steps"]["guided"].any()
    assert_same_rows(b, rows(store, s_dev))
    assert_same_rows(b, rows(store, resumed))
