"""The native four-room engine (ebtl_core/envs/fourrooms/native.py) against the minigrid reference.

Both engines are driven with the same seeds and the same actions, and everything they return is
compared at every step: observations (dtype and values), rewards, terminated, truncated and the
whole info dict (action_mask, familiar, episode_step, agent_cell, agent_dir, final_obs, success,
episode statistics), plus the full ``state_dict()`` every so often (the checkpoint format is shared).
A checkpoint taken on either engine resumes on the other and continues identically.

The default suite runs a few thousand steps per configuration; ``-m slow`` runs longer drives over
every room size.
"""
from __future__ import annotations

import functools
import io

import numpy as np
import pytest
import torch

from ebtl_core.envs.base import BatchedEnv
from ebtl_core.envs.fourrooms import FourRoomsBatched, FourRoomsConfig, FourRoomsEnv, FourRoomsNative, FourRoomsTorch, make_batched
from ebtl_core.envs.fourrooms import draws
from ebtl_core.recipe import identity_dump
from ebtl_core.safe_state import check_plain, from_safe, to_safe

TASKS = [("alt_goal", "source"), ("alt_goal", "target"), ("locked_room", "source"), ("locked_room", "target")]
OBSERVATIONS = ["full", "agent_view"]
# valid actions weighted towards the ones that change the grid (pickup, toggle), so keys and doors get used
WEIGHTS = np.array([1.0, 1.0, 3.0, 6.0, 1.0, 6.0, 1.0])


def same(a, b) -> bool:
    """Equal trees: same keys, same types, arrays of the same dtype, shape and bytes (bit for bit)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(map(same, a, b))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    return a == b


def assert_same(a, b, path: str = "") -> None:
    if same(a, b):
        return
    # find the first difference, for the message
    assert type(a) is type(b), f"{path}: {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, dict):
        assert a.keys() == b.keys(), f"{path}: keys {sorted(a)} != {sorted(b)}"
        for k in a:
            assert_same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), f"{path}: length {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, f"{path}: {a.dtype}{a.shape} != {b.dtype}{b.shape}"
        raise AssertionError(f"{path}: values differ at {np.argwhere(a != b)[:5].tolist()}")
    raise AssertionError(f"{path}: {a!r} != {b!r}")


def valid_actions(rng: np.random.Generator, mask: np.ndarray) -> np.ndarray:
    return np.argmax(rng.random(mask.shape) * WEIGHTS * mask, axis=1)


def save_load(state: dict) -> dict:
    """Through a checkpoint file: torch.save / torch.load(weights_only=True)."""
    buf = io.BytesIO()
    torch.save(to_safe(state), buf)
    buf.seek(0)
    return from_safe(torch.load(buf, weights_only=True))


def max_steps_for(task: str, variant: str) -> int:
    # the locked target needs time for key, door and goal; elsewhere short episodes give many ends
    return 120 if (task, variant) == ("locked_room", "target") else 30


class Coverage:
    """What a drive went through (read from the reference's live minigrid copies)."""

    def __init__(self):
        self.dones = self.successes = self.truncations = self.carried = self.opened = self.closed = 0
        self.multi_reset_steps = 0

    def add(self, ref: FourRoomsBatched, term: np.ndarray, trunc: np.ndarray) -> None:
        self.dones += int((term | trunc).sum())
        self.successes += int(term.sum())
        self.truncations += int(trunc.sum())
        self.multi_reset_steps += int((term | trunc).sum() > 4)  # the engine's vectorised episode start
        if ref.envs[0]._locked:
            for e in ref.envs:
                door = e.grid.get(*e.door_pos)
                self.carried += e.carrying is not None
                self.opened += door.is_open
                self.closed += not door.is_open and not door.is_locked


def drive(cfg: FourRoomsConfig, seed: int, steps: int, state_every: int = 250, any_action_every: int = 0,
          resets_at: tuple[int, ...] = ()) -> Coverage:
    """Step both engines with the same actions; compare everything they return at every step."""
    ref, nat = FourRoomsBatched(cfg, seed=seed), FourRoomsNative(cfg, seed=seed)
    assert_same(ref.state_dict(), nat.state_dict(), "state before reset")
    out = ref.reset()
    assert_same(out, nat.reset(), "reset")
    info = out[1]
    rng = np.random.default_rng(seed + 1)
    cov = Coverage()
    for t in range(steps):
        if t in resets_at:  # a reset without a seed continues each copy's generator; with one, reseeds
            out = ref.reset(seed=seed + 7 if t % 2 else None)
            assert_same(out, nat.reset(seed=seed + 7 if t % 2 else None), f"reset at step {t}")
            info = out[1]
        if any_action_every and t % any_action_every == 0:
            actions = rng.integers(0, 7, cfg.num_envs)  # masked actions too: minigrid semantics
        else:
            actions = valid_actions(rng, info["action_mask"])
        out = ref.step(actions.copy())
        assert_same(out, nat.step(actions.copy()), f"step {t}")
        info = out[4]
        cov.add(ref, out[2], out[3])
        if state_every and t % state_every == state_every - 1:
            assert_same(ref.state_dict(), nat.state_dict(), f"state_dict after step {t}")
    assert_same(ref.state_dict(), nat.state_dict(), "final state_dict")
    return cov


def check_coverage(cov: Coverage, task: str, variant: str) -> None:
    """The drive compared episode ends of both kinds and, in the locked target, key and door use."""
    assert cov.dones > 5 and cov.successes > 0 and cov.truncations > 0, vars(cov)
    if (task, variant) == ("locked_room", "target"):
        assert cov.carried > 0 and cov.opened > 0 and cov.closed > 0, vars(cov)


def config(task: str, variant: str, observation: str = "full", room_size: int = 3, **kw) -> FourRoomsConfig:
    start = None
    if task == "locked_room" and (observation != "full" or room_size != 3):
        start = [1, 2, 3, 4]  # some starts in the lower rooms: goals are reached in short drives too
    return FourRoomsConfig(task=task, variant=variant, observation=observation, room_size=room_size,
                           max_steps=max_steps_for(task, variant), start_rooms=start, **{"num_envs": 6, **kw})


# --------------------------------------------------------------------------------------------------
# parity, step for step
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("observation", OBSERVATIONS)
@pytest.mark.parametrize("task,variant", TASKS)
def test_parity_with_reference(task, variant, observation):
    steps = 1000 if observation == "full" else 300  # the reference's egocentric view is slow
    cov = drive(config(task, variant, observation), seed=17, steps=steps, resets_at=(steps // 3, steps // 2 + 1))
    check_coverage(cov, task, variant)


@pytest.mark.parametrize("observation", OBSERVATIONS)
@pytest.mark.parametrize("task,variant", TASKS)
def test_parity_room_size_5(task, variant, observation):
    steps = 800 if observation == "full" else 150
    check_coverage(drive(config(task, variant, observation, room_size=5), seed=4, steps=steps), task, variant)


@pytest.mark.parametrize("task,variant,observation", [*[(t, v, "full") for t, v in TASKS],
                                                      ("locked_room", "target", "agent_view")])
def test_parity_minigrid_reward(task, variant, observation):
    steps = 700 if observation == "full" else 300
    check_coverage(drive(config(task, variant, observation, reward="minigrid"), seed=5, steps=steps), task, variant)


@pytest.mark.parametrize("task,variant", TASKS)
def test_parity_with_any_actions(task, variant):
    """Masked actions (drop, done, walking into walls, toggling nothing) are executed as minigrid does."""
    steps = 1500 if (task, variant) == ("locked_room", "target") else 600
    check_coverage(drive(config(task, variant), seed=9, steps=steps, any_action_every=2), task, variant)


@pytest.mark.parametrize("observation", OBSERVATIONS)
@pytest.mark.parametrize("task,variant", [("alt_goal", "target"), ("locked_room", "target")])
def test_parity_many_copies_resetting_together(task, variant, observation):
    """64 copies with a short limit: many copies end on the same step (the vectorised episode start)."""
    cfg = FourRoomsConfig(task=task, variant=variant, observation=observation, num_envs=64, max_steps=10,
                          start_rooms=[1, 2, 3, 4] if task == "locked_room" else None)
    cov = drive(cfg, seed=3, steps=60 if observation == "full" else 15, state_every=20)
    assert cov.multi_reset_steps > 0 and cov.successes > 0


def test_parity_other_start_rooms_and_single_copy():
    cfg = FourRoomsConfig(task="alt_goal", variant="target", num_envs=1, max_steps=25, start_rooms=[3])
    check_coverage(drive(cfg, seed=0, steps=600), "alt_goal", "target")
    cfg = FourRoomsConfig(task="locked_room", variant="target", num_envs=3, room_size=2, max_steps=80,
                          start_rooms=[2, 4])
    check_coverage(drive(cfg, seed=1, steps=800), "locked_room", "target")


def test_parity_with_integers_draws(monkeypatch):
    """The engine's fallback draws (Generator.integers itself) give the same episodes."""
    monkeypatch.setattr(draws, "fast_draws_exact", lambda: False)
    cfg = FourRoomsConfig(task="locked_room", variant="target", num_envs=4, max_steps=40)
    env = FourRoomsNative(cfg, seed=0)
    env.reset()
    assert all(isinstance(d, functools.partial) and d.func is draws.integers for d in env._draw)
    drive(cfg, seed=0, steps=400)


@pytest.mark.slow
@pytest.mark.parametrize("room_size", [2, 3, 4, 5, 6, 7, 8])
@pytest.mark.parametrize("observation", OBSERVATIONS)
@pytest.mark.parametrize("task,variant", TASKS)
def test_parity_long(task, variant, observation, room_size):
    steps = 10000 if observation == "full" else 2500
    limit = max_steps_for(task, variant) * (1 + room_size // 3)
    for reward in ("constant", "minigrid"):
        cfg = FourRoomsConfig(task=task, variant=variant, observation=observation, room_size=room_size,
                              num_envs=16, max_steps=limit, reward=reward)
        cov = drive(cfg, seed=100 + room_size, steps=steps, state_every=1000, any_action_every=5,
                    resets_at=(steps // 2,))
        assert cov.dones > 20 and cov.truncations > 0


# --------------------------------------------------------------------------------------------------
# draws
# --------------------------------------------------------------------------------------------------


def test_bounded_draws_are_generator_integers():
    """draws.bounded(k) == Generator.integers(k), values and generator state, including numpy's rejection
    (forced by a buffered 32-bit value of 0 with k = 3) and k = 1 (no draw). If this fails, numpy
    changed integers(); the engine then calls integers() itself (slower, still exact)."""
    assert draws.fast_draws_exact()
    ks = [1, 2, 3, 4, 8, 9, 12, 16, 18, 25, 63, 64, 100, 128, 2**20 + 3, 2**31, 2**32 - 5]
    for seed in range(20):
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        c = b.bit_generator.ctypes
        for k in ks * 3:
            assert int(a.integers(k)) == draws.bounded(c.next_uint32, c.state, k), (seed, k)
        assert a.bit_generator.state == b.bit_generator.state
    a, b = np.random.default_rng(1), np.random.default_rng(1)
    for g in (a, b):
        st = g.bit_generator.state
        st["has_uint32"], st["uinteger"] = 1, 0
        g.bit_generator.state = st
    c = b.bit_generator.ctypes
    assert int(a.integers(3)) == draws.bounded(c.next_uint32, c.state, 3)
    assert a.bit_generator.state == b.bit_generator.state


# --------------------------------------------------------------------------------------------------
# checkpoints across engines
# --------------------------------------------------------------------------------------------------


ENGINE_CLASSES = {"native": FourRoomsNative, "minigrid": FourRoomsBatched}


@pytest.mark.parametrize("task,variant,observation", [("alt_goal", "target", "full"), ("locked_room", "source", "full"),
                                                      ("locked_room", "target", "full"),
                                                      ("locked_room", "target", "agent_view")])
@pytest.mark.parametrize("saved_on,resumed_on", [("minigrid", "native"), ("native", "minigrid"), ("native", "native")])
def test_resume_across_engines(task, variant, observation, saved_on, resumed_on):
    """A run checkpointed on one engine resumes on the other and continues exactly as it would have."""
    cfg = FourRoomsConfig(task=task, variant=variant, observation=observation, num_envs=5, max_steps=80)
    original = ENGINE_CLASSES[saved_on](cfg, seed=21)
    rng = np.random.default_rng(0)
    _, info = original.reset()
    locked = (task, variant) == ("locked_room", "target")
    for t in range(2000):  # in the locked target: on until some copy carries the key, mid-episode
        if t >= 150 and not (locked and not any(s["carrying"] for s in original.state_dict()["envs"])):
            break
        _, _, _, _, info = original.step(valid_actions(rng, info["action_mask"]))
    state = save_load(original.state_dict())
    check_plain(state)
    resumed = ENGINE_CLASSES[resumed_on](cfg, seed=999)  # another construction seed: the state overrides it
    resumed.load_state_dict(state)
    assert_same(resumed.state_dict(), original.state_dict(), "state after load")
    assert_same(resumed.observe(), original.observe(), "observation after load")
    dones = 0
    for t in range(150):
        actions = valid_actions(rng, info["action_mask"])
        out = original.step(actions.copy())
        assert_same(resumed.step(actions.copy()), out, f"step {t} after resume")
        info = out[4]
        dones += int((out[2] | out[3]).sum())
    assert dones > 0
    assert_same(resumed.reset(), original.reset(), "reset after resume")  # the generators continue alike


@pytest.mark.parametrize("saved_on,resumed_on", [("minigrid", "native"), ("native", "minigrid")])
def test_resume_before_first_reset_across_engines(saved_on, resumed_on):
    cfg = FourRoomsConfig(task="locked_room", variant="target", num_envs=3)
    original = ENGINE_CLASSES[saved_on](cfg, seed=5)
    resumed = ENGINE_CLASSES[resumed_on](cfg, seed=6)
    resumed.load_state_dict(save_load(original.state_dict()))
    assert_same(resumed.state_dict(), original.state_dict())
    assert_same(resumed.reset(), original.reset())  # both use construction seed 5


def test_load_refuses_states_that_do_not_fit():
    base = dict(task="locked_room", variant="target", num_envs=2)
    src = FourRoomsNative(FourRoomsConfig(**base), seed=0)
    src.reset()
    state = src.state_dict()
    with pytest.raises(ValueError, match="copies"):
        FourRoomsNative(FourRoomsConfig(**{**base, "num_envs": 3}), seed=0).load_state_dict(state)
    with pytest.raises(ValueError, match="does not fit this 13x13"):
        FourRoomsNative(FourRoomsConfig(**base, room_size=5), seed=0).load_state_dict(state)
    with pytest.raises(ValueError, match="layout"):
        FourRoomsNative(FourRoomsConfig(**{**base, "variant": "source"}), seed=0).load_state_dict(state)
    mixed = FourRoomsNative(FourRoomsConfig(**base), seed=0).state_dict()
    mixed["envs"][1] = state["envs"][1]
    with pytest.raises(ValueError, match="never were"):
        FourRoomsNative(FourRoomsConfig(**base), seed=0).load_state_dict(mixed)
    untouched = FourRoomsNative(FourRoomsConfig(**base), seed=0)
    before = untouched.state_dict()
    bad = src.state_dict()
    bad["envs"][1]["grid"][1, 1] = (6, 0, 0)  # a ball: no four-room task has one
    with pytest.raises(ValueError, match="holds"):
        untouched.load_state_dict(bad)
    assert_same(untouched.state_dict(), before)  # a refused state changes nothing


# --------------------------------------------------------------------------------------------------
# contract, errors, config
# --------------------------------------------------------------------------------------------------


def test_native_is_the_default_engine_and_minigrid_stays_reachable():
    cfg = FourRoomsConfig(task="alt_goal", num_envs=3)
    assert cfg.engine == "native" and cfg.reward == "constant"
    env = make_batched(cfg, seed=0)
    assert isinstance(env, FourRoomsNative) and isinstance(env, BatchedEnv)
    assert (env.num_envs, env.num_actions, env.obs_shape, env.obs_dtype) == (3, 7, (9, 9, 3), np.dtype(np.uint8))
    assert isinstance(make_batched(cfg.model_copy(update={"engine": "minigrid"}), seed=0), FourRoomsBatched)
    view = make_batched(FourRoomsConfig(task="alt_goal", num_envs=2, observation="agent_view"), seed=0)
    assert view.obs_shape == (7, 7, 3) and view.reset()[0].shape == (2, 7, 7, 3)
    env.set_global_step(10)
    env.close()


def test_new_keys_keep_the_identity_of_existing_runs():
    cfg = FourRoomsConfig(task="alt_goal")
    assert "engine" not in identity_dump(cfg) and "reward" not in identity_dump(cfg)
    assert identity_dump(cfg) == identity_dump(FourRoomsConfig(task="alt_goal", engine="native", reward="constant"))
    assert identity_dump(FourRoomsConfig(task="alt_goal", reward="minigrid"))["reward"] == "minigrid"
    assert identity_dump(FourRoomsConfig(task="alt_goal", engine="minigrid"))["engine"] == "minigrid"
    for name in ("engine", "reward"):
        assert FourRoomsConfig.model_fields[name].json_schema_extra == {"added_later": True}
    with pytest.raises(ValueError):
        FourRoomsConfig(task="alt_goal", engine="jax")
    with pytest.raises(ValueError):
        FourRoomsConfig(task="alt_goal", reward="shaped")


def test_step_errors():
    env = FourRoomsNative(FourRoomsConfig(task="alt_goal", num_envs=3), seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3, dtype=np.int64))
    env.reset()
    for bad in ([0, 1, 7], [0, -1, 2]):
        with pytest.raises(ValueError, match=r"0\.\.6"):
            env.step(np.array(bad))
    with pytest.raises(ValueError):
        env.step(np.zeros(4, dtype=np.int64))  # not one action per copy
    with pytest.raises(ValueError, match="dtype"):
        env.step(np.array(["a", "b", "c"]))
    obs, *_ = env.step(np.array([0.0, 1.0, 2.0]))  # float and narrower int actions are fine
    env.step(np.array([2, 2, 2], dtype=np.int8))


def test_returned_arrays_are_fresh():
    """The caller may keep (and even change) what reset and step return: the engine's state is unaffected."""
    cfg = FourRoomsConfig(task="locked_room", variant="target", num_envs=4, max_steps=15)
    ref, nat = FourRoomsBatched(cfg, seed=2), FourRoomsNative(cfg, seed=2)

    def scribble(tree) -> None:
        for x in (tree.values() if isinstance(tree, dict) else tree):
            if isinstance(x, (dict, tuple)):
                scribble(x)
            else:
                x[...] = 0

    out = ref.reset()
    mine = nat.reset()
    assert_same(mine, out)
    scribble(mine)
    info = out[1]
    rng = np.random.default_rng(0)
    for t in range(60):
        a = valid_actions(rng, info["action_mask"])
        out = ref.step(a)
        mine = nat.step(a)
        assert_same(mine, out, f"step {t}")
        scribble(mine)
        info = out[4]


def test_envs_snapshot_renders_the_copies():
    from ebtl_core.envs.fourrooms import render_text

    env = FourRoomsNative(FourRoomsConfig(task="locked_room", variant="target", num_envs=2), seed=4)
    obs, info = env.reset()
    copies = env.envs
    assert all(isinstance(e, FourRoomsEnv) for e in copies)
    for i, e in enumerate(copies):
        assert tuple(e.agent_pos) == tuple(info["agent_cell"][i]) and e.agent_dir == info["agent_dir"][i]
        assert "k" in render_text(e) and "L" in render_text(e)
    copies[0].step(2)  # a snapshot: stepping it leaves the engine alone
    assert_same(env.observe(), (obs, info))


def test_minigrid_reward_value():
    """reward: minigrid pays MiniGrid's 1 - 0.9 * t / T at the goal; constant pays exactly 1.0."""
    for reward in ("constant", "minigrid"):
        cfg = FourRoomsConfig(task="alt_goal", variant="source", num_envs=8, max_steps=40, reward=reward)
        env = FourRoomsNative(cfg, seed=0)
        rng = np.random.default_rng(0)
        _, info = env.reset()
        paid = []
        for _ in range(600):
            _, r, term, trunc, info = env.step(valid_actions(rng, info["action_mask"]))
            for i in np.flatnonzero(term):
                t = int(info["episode"]["length"][i])
                expected = 1.0 if reward == "constant" else np.float32(1 - 0.9 * (t / 40))
                assert r[i] == expected and info["episode"]["return"][i] == expected
                paid.append(t)
            assert np.all(r[~term] == 0)
        assert len(set(paid)) > 3  # goals reached at several different steps


# --------------------------------------------------------------------------------------------------
# the torch engine (FourRoomsTorch): the numpy engine on tensors, on a device
# --------------------------------------------------------------------------------------------------


def to_numpy(tree):
    if isinstance(tree, dict):
        return {k: to_numpy(v) for k, v in tree.items()}
    if isinstance(tree, tuple):
        return tuple(to_numpy(v) for v in tree)
    if isinstance(tree, torch.Tensor):
        return tree.cpu().numpy()
    return tree


DEVICES = ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device"))]


def drive_torch(cfg: FourRoomsConfig, seed: int, steps: int, device: str = "cpu") -> int:
    """Step the numpy and the torch engine with the same actions (the torch one gets them as tensors
    on every other step); compare everything, as numpy, at every step. Returns the episode ends."""
    ref, tor = FourRoomsNative(cfg, seed=seed), FourRoomsTorch(cfg, seed=seed, device=device)
    assert_same(ref.state_dict(), tor.state_dict(), "state before reset")
    out = ref.reset()
    mine = tor.reset()
    assert isinstance(mine[0], torch.Tensor) and mine[0].device.type == device
    assert_same(out, to_numpy(mine), "reset")
    info, rng, dones = out[1], np.random.default_rng(seed), 0
    for t in range(steps):
        a = rng.integers(0, 7, cfg.num_envs) if t % 5 == 0 else valid_actions(rng, info["action_mask"])
        out = ref.step(a.copy())
        assert_same(out, to_numpy(tor.step(torch.as_tensor(a, device=device) if t % 2 else a.copy())), f"step {t}")
        info = out[4]
        dones += int((out[2] | out[3]).sum())
    assert_same(ref.state_dict(), tor.state_dict(), "final state_dict")
    return dones


@pytest.mark.parametrize("observation", OBSERVATIONS)
@pytest.mark.parametrize("task,variant", TASKS)
def test_torch_engine_matches_numpy_engine(task, variant, observation):
    cfg = FourRoomsConfig(task=task, variant=variant, observation=observation, num_envs=8, max_steps=40,
                          reward="minigrid" if task == "locked_room" else "constant")
    assert drive_torch(cfg, seed=6, steps=200) > 10


@pytest.mark.parametrize("device", DEVICES)
def test_torch_engine_many_copies(device):
    cfg = FourRoomsConfig(task="locked_room", variant="target", num_envs=64, max_steps=10, start_rooms=[1, 2, 3, 4])
    assert drive_torch(cfg, seed=2, steps=30, device=device) > 100


def test_torch_engine_checkpoints_with_the_other_engines():
    cfg = FourRoomsConfig(task="locked_room", variant="target", num_envs=4, max_steps=50)
    tor = FourRoomsTorch(cfg, seed=1)
    ref = FourRoomsBatched(cfg, seed=1)
    _, info = ref.reset()
    tor.reset()
    rng = np.random.default_rng(0)
    for _ in range(120):
        a = valid_actions(rng, info["action_mask"])
        _, _, _, _, info = ref.step(a)
        tor.step(a)
    assert_same(tor.state_dict(), ref.state_dict())
    resumed = FourRoomsTorch(cfg, seed=9)
    resumed.load_state_dict(save_load(ref.state_dict()))  # minigrid -> torch
    back = FourRoomsBatched(cfg, seed=9)
    back.load_state_dict(save_load(tor.state_dict()))  # torch -> minigrid
    for t in range(100):
        a = valid_actions(rng, info["action_mask"])
        out = ref.step(a)
        assert_same(to_numpy(resumed.step(a)), out, f"step {t}")
        assert_same(back.step(a), out, f"step {t}")
        info = out[4]
    assert all(isinstance(e, FourRoomsEnv) for e in resumed.envs)


def test_torch_engine_errors():
    env = FourRoomsTorch(FourRoomsConfig(task="alt_goal", num_envs=2), seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2, dtype=np.int64))
    env.reset()
    with pytest.raises(ValueError, match=r"0\.\.6"):
        env.step(torch.tensor([0, 9]))
    with pytest.raises(ValueError, match="one per copy"):
        env.step(np.zeros(3, dtype=np.int64))
