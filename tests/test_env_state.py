"""Env state for checkpoints: ``state_dict()`` / ``load_state_dict()`` of the batched envs (MiniGrid's
two engines, native and minigrid, and Overcooked).

A state taken mid-run, saved with ``torch.save`` and read back with ``torch.load(weights_only=True)``
(numpy arrays travel as tensors through ``ebtl_core.safe_state``), restores into a freshly built env
that then steps exactly as the original does: observations, rewards, terminated/truncated and every
info array, across episode ends (same-step autoreset, final_obs, episode statistics).
"""
from __future__ import annotations

import copy
import io

import numpy as np
import pytest
import torch

from ebtl_core.envs.fourrooms import FourRoomsConfig, FourRoomsEnv
from ebtl_core.envs.fourrooms import make_batched as make_fourrooms
from ebtl_core.envs.overcooked import OvercookedConfig, facing_spots
from ebtl_core.envs.overcooked import make_batched as make_overcooked
from ebtl_core.safe_state import check_plain, from_safe, to_safe

PLAIN = (type(None), bool, int, float, str, np.ndarray)
# MiniGrid actions weighted towards the ones that change the grid (pickup, toggle), among the valid ones
FOURROOMS_WEIGHTS = np.array([1.0, 1.0, 3.0, 6.0, 1.0, 6.0, 1.0])
# Overcooked: interact more often than the moves, so dispensers, the pot and deliveries get used
OVERCOOKED_P = np.array([1.0, 1.0, 1.0, 1.0, 0.5, 3.0]) / 7.5


def save_load(state: dict) -> dict:
    buf = io.BytesIO()
    torch.save(to_safe(state), buf)
    buf.seek(0)
    return from_safe(torch.load(buf, weights_only=True))


def plain_types(obj, seen: set) -> set:
    """Every type in a state tree (dict keys included)."""
    seen.add(type(obj))
    if isinstance(obj, dict):
        for k, v in obj.items():
            seen.add(type(k))
            plain_types(v, seen)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            plain_types(v, seen)
    return seen


def assert_plain(state: dict) -> None:
    check_plain(state)
    types = plain_types(state, set())
    assert types <= set(PLAIN) | {dict, list}, types - set(PLAIN)
    assert bytes not in types and bytearray not in types


def assert_same(a, b, path="") -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), path
        for k in a:
            assert_same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, path
        assert np.array_equal(a, b), path
    else:
        assert a == b, path


def fourrooms_actions(rng: np.random.Generator, mask: np.ndarray) -> np.ndarray:
    w = rng.random(mask.shape) * FOURROOMS_WEIGHTS * mask
    return np.argmax(w, axis=1)


# --------------------------------------------------------------------------------------------------
# MiniGrid
# --------------------------------------------------------------------------------------------------

MINIGRID = [(task, variant, obs) for task in ("alt_goal", "locked_room") for variant in ("source", "target")
            for obs in ("full", "agent_view")]
ENGINES = ["native", "minigrid"]


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("task,variant,observation", MINIGRID)
def test_fourrooms_state_round_trip(task, variant, observation, engine):
    n = 6 if observation == "full" else 3
    cfg = FourRoomsConfig(task=task, variant=variant, observation=observation, num_envs=n, max_steps=60, engine=engine)
    env = make_fourrooms(cfg, seed=3)
    rng = np.random.default_rng(0)
    _, info = env.reset()
    locked = task == "locked_room" and variant == "target"

    def key_and_door_used() -> bool:  # some copy carries the key and some door is unlocked
        copies = env.envs
        return (any(e.carrying is not None for e in copies)
                and any(not e.grid.get(*e.door_pos).is_locked for e in copies))

    for t in range(3000):  # a few hundred steps; in the locked target on until the key and door are in use
        if t >= 300 and not (locked and not key_and_door_used()):
            break
        _, _, _, _, info = env.step(fourrooms_actions(rng, info["action_mask"]))
    assert not locked or key_and_door_used()

    state = env.state_dict()
    assert_plain(state)
    fresh = make_fourrooms(cfg, seed=99)  # a different construction seed: the state overrides it
    fresh.load_state_dict(save_load(state))
    assert_same(fresh.observe(), env.observe())
    assert_same(fresh.state_dict(), env.state_dict())

    info_now = info
    dones = 0
    for t in range(300):
        a = fourrooms_actions(rng, info_now["action_mask"])
        o1, r1, te1, tr1, i1 = env.step(a.copy())
        o2, r2, te2, tr2, i2 = fresh.step(a.copy())
        for name, x, y in (("obs", o1, o2), ("reward", r1, r2), ("terminated", te1, te2), ("truncated", tr1, tr2)):
            assert_same(x, y, f"step {t} {name}")
        assert_same(i1, i2, f"step {t} info")
        dones += int((te1 | tr1).sum())
        info_now = i1
    assert dones > 0  # the comparison crossed episode ends (autoreset, final_obs, episode stats)
    # a reset without a seed continues each copy's generator identically too
    assert_same(env.reset(), fresh.reset())


@pytest.mark.parametrize("engine", ENGINES)
def test_fourrooms_state_before_first_reset(engine):
    cfg = FourRoomsConfig(task="locked_room", variant="target", num_envs=3, engine=engine)
    env = make_fourrooms(cfg, seed=5)
    state = save_load(env.state_dict())
    fresh = make_fourrooms(cfg, seed=6)
    fresh.load_state_dict(state)
    assert_same(env.reset(), fresh.reset())  # both use construction seed 5


def test_fourrooms_single_env_state():
    env = FourRoomsEnv(task="locked_room", variant="target")
    env.reset(seed=1)
    for a in (0, 2, 2, 1, 2, 3, 5, 2):
        env.step(a)
    fresh = FourRoomsEnv(task="locked_room", variant="target")
    fresh.load_state_dict(save_load(env.state_dict()))
    for a in (2, 2, 0, 2, 5, 2, 1, 2, 2, 3, 2):
        o1, r1, te1, tr1, i1 = env.step(a)
        o2, r2, te2, tr2, i2 = fresh.step(a)
        assert np.array_equal(o1, o2) and (r1, te1, tr1) == (r2, te2, tr2)
        assert_same(i1, i2)


@pytest.mark.parametrize("engine", ENGINES)
def test_fourrooms_state_is_a_snapshot(engine):
    cfg = FourRoomsConfig(task="alt_goal", variant="target", num_envs=2, engine=engine)
    env = make_fourrooms(cfg, seed=0)
    env.reset()
    state = env.state_dict()
    frozen = copy.deepcopy(state)
    for _ in range(30):
        env.step(np.array([2, 0]))
    assert_same(state, frozen)


@pytest.mark.parametrize("engine", ENGINES)
def test_fourrooms_state_refuses_another_size(engine):
    state = make_fourrooms(FourRoomsConfig(task="alt_goal", num_envs=2, engine=engine), seed=0).state_dict()
    with pytest.raises(ValueError):
        make_fourrooms(FourRoomsConfig(task="alt_goal", num_envs=3, engine=engine), seed=0).load_state_dict(state)


# --------------------------------------------------------------------------------------------------
# Overcooked
# --------------------------------------------------------------------------------------------------


def oc_cfg(layout: str, **kw) -> OvercookedConfig:
    base = dict(layout=layout, ingredients=["onion", "tomato", "fish"], recipes=["onion", "tomato", "fish"],
                source_recipes=["onion"], num_envs=16, episode_length=80, cook_time=3, shaping_horizon=200_000)
    return OvercookedConfig(**{**base, **kw})


@pytest.mark.parametrize("layout", ["simple", "ring"])
def test_overcooked_state_round_trip(layout):
    cfg = oc_cfg(layout)
    env = make_overcooked(cfg, seed=4)
    env.set_global_step(50_000)
    rng = np.random.default_rng(1)
    env.reset()
    for _ in range(300):
        env.step(rng.choice(6, size=cfg.num_envs, p=OVERCOOKED_P))
    # random actions rarely cook: put four copies next to a delivery or a plating, the next action interacts
    face = {}
    for i, (held, station, extra) in enumerate([
        ("onion_soup", "serve", {}), ("tomato_soup", "serve", {}),
        ("dish", "pot", {"pot": (0, 0, 3), "pot_timer": 3}), ("onion", "pot", {"pot": (2, 0, 0)}),
    ]):
        spot, d = facing_spots(layout, env.copy_state(i)["stations"][station])[0]
        env.set_copy_state(i, agent=spot, facing=d, held=held, **extra)
        face[i] = station

    state = env.state_dict()
    assert_plain(state)
    fresh = make_overcooked(cfg, seed=123)
    fresh.load_state_dict(save_load(state))
    assert_same(fresh.observe(), env.observe())
    assert fresh.global_step == env.global_step

    dones, deliveries = 0, 0.0
    for t in range(300):
        a = rng.choice(6, size=cfg.num_envs, p=OVERCOOKED_P)
        if t == 0:
            a[list(face)] = 5  # interact
        o1, r1, te1, tr1, i1 = env.step(a.copy())
        o2, r2, te2, tr2, i2 = fresh.step(a.copy())
        for name, x, y in (("obs", o1, o2), ("reward", r1, r2), ("terminated", te1, te2), ("truncated", tr1, tr2)):
            assert_same(x, y, f"step {t} {name}")
        assert_same(i1, i2, f"step {t} info")
        if tr1.any():
            dones += 1
            deliveries += float(i1["episode"]["correct_deliveries"].sum() + i1["episode"]["wrong_deliveries"].sum())
    assert dones >= 3  # episode ends: autoreset, final_obs, episode statistics
    assert deliveries >= 2  # deliveries redraw the recipe from the buffered draws
    assert_same(env.reset(), fresh.reset())  # the generators continue identically
    assert_same(env.reset(seed=7), fresh.reset(seed=7))  # and reseeding uses the same copy offset


def test_overcooked_state_before_first_reset_and_copy_offset():
    from ebtl_core.envs.overcooked import OvercookedBatched

    cfg = oc_cfg("simple", num_envs=2)
    env = OvercookedBatched(cfg, seed=3, copy_offset=5)
    fresh = OvercookedBatched(cfg, seed=0)
    fresh.load_state_dict(save_load(env.state_dict()))
    with pytest.raises(RuntimeError):
        fresh.step(np.zeros(2, np.intp))  # still needs its reset, as the original does
    assert_same(env.reset(), fresh.reset())
    assert_same(env.reset(seed=11), fresh.reset(seed=11))


def test_overcooked_state_is_a_snapshot():
    env = make_overcooked(oc_cfg("ring", num_envs=3), seed=0)
    env.reset()
    state = env.state_dict()
    frozen = copy.deepcopy(state)
    for _ in range(100):
        env.step(np.full(3, 5))
        env.step(np.array([0, 1, 2]))
    assert_same(state, frozen)


def test_overcooked_state_refuses_another_layout():
    state = make_overcooked(oc_cfg("simple", num_envs=2), seed=0).state_dict()
    with pytest.raises(ValueError):
        make_overcooked(oc_cfg("ring", num_envs=2), seed=0).load_state_dict(state)
