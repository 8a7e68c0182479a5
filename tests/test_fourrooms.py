"""Tests of the MiniGrid four-room tasks (ebtl_core/envs/fourrooms/)."""
from __future__ import annotations

from collections import Counter, deque

import gymnasium as gym
import numpy as np
import pytest
from minigrid.core.constants import COLOR_TO_IDX, OBJECT_TO_IDX
from minigrid.core.world_object import Door, Goal, Key, Wall
from minigrid.minigrid_env import MiniGridEnv
from pydantic import ValidationError

from ebtl_core.envs import fourrooms as fr
from ebtl_core.envs.base import BatchedEnv
from ebtl_core.envs.fourrooms import (
    ENV_IDS,
    FourRoomsConfig,
    FourRoomsEnv,
    doorways,
    grid_side,
    make_batched,
    room_cells,
    room_of,
)

TASKS = [("alt_goal", "source"), ("alt_goal", "target"), ("locked_room", "source"), ("locked_room", "target")]
LEFT, RIGHT, FORWARD, PICKUP, DROP, TOGGLE, DONE = range(7)
RIGHT_DIR, DOWN_DIR, LEFT_DIR, UP_DIR = range(4)


def make(task="alt_goal", variant="source", seed=0, **kw) -> FourRoomsEnv:
    env = FourRoomsEnv(task=task, variant=variant, **kw)
    env.reset(seed=seed)
    return env


def place(env: FourRoomsEnv, pos, direction) -> None:
    """Put the agent at ``pos`` facing ``direction`` (the cell must be free)."""
    assert env.grid.get(*pos) is None
    env.agent_pos = tuple(pos)
    env.agent_dir = direction


def full_obs_reference(env: FourRoomsEnv) -> np.ndarray:
    """What minigrid's FullyObsWrapper would return."""
    full = env.grid.encode()
    full[env.agent_pos[0]][env.agent_pos[1]] = np.array(
        [OBJECT_TO_IDX["agent"], COLOR_TO_IDX["red"], env.agent_dir]
    )
    return full


def expected_mask(env: FourRoomsEnv) -> np.ndarray:
    """The appendix's five rules, written independently of the implementation."""
    front = env.grid.get(*env.front_pos)
    kind = None if front is None else front.type
    return np.array(
        [True, True, kind != "wall", kind == "key", False, kind == "door", False], dtype=bool
    )


# ----------------------------------------------------------------------------------------------
# geometry
# ----------------------------------------------------------------------------------------------


def test_default_geometry_is_9x9_with_numbered_rooms():
    env = make()
    assert env.width == env.height == grid_side(3) == 9
    expected = [
        "#########",
        "#111#222#",
        "#111.222#",
        "#111#222#",
        "##.###.##",
        "#444#333#",
        "#444.333#",
        "#444#333#",
        "#########",
    ]
    for y, row in enumerate(expected):
        for x, ch in enumerate(row):
            cell = env.grid.get(x, y)
            if ch == "#":
                assert isinstance(cell, Wall), (x, y)
                assert env.room_of(x, y) is None
            elif ch == ".":
                assert cell is None, (x, y)
                assert env.room_of(x, y) is None
            else:
                assert env.room_of(x, y) == int(ch), (x, y)
                assert cell is None or isinstance(cell, Goal)
    assert doorways(3) == {"1-2": (4, 2), "2-3": (6, 4), "3-4": (4, 6), "4-1": (2, 4)}


@pytest.mark.parametrize("r", range(2, 9))
def test_geometry_all_room_sizes(r):
    side = grid_side(r)
    assert side == 2 * r + 3
    counts = Counter(room_of(x, y, r) for x in range(side) for y in range(side))
    assert all(counts[k] == r * r for k in (1, 2, 3, 4))
    for k in (1, 2, 3, 4):
        assert sorted(room_cells(k, r)) == sorted(
            (x, y) for x in range(side) for y in range(side) if room_of(x, y, r) == k
        )
    # each doorway joins exactly the two rooms it names, at the centre of its segment
    for name, (x, y) in doorways(r).items():
        a, b = (int(s) for s in name.split("-"))
        nbrs = {room_of(x + dx, y + dy, r) for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))} - {None}
        assert nbrs == {a, b}, (name, (x, y))
        along = y if x == r + 1 else x
        first = 1 if along <= r else r + 2
        assert along - first == (r - 1) // 2
    env = make(room_size=r, seed=r)
    for x, y in doorways(r).values():
        assert env.grid.get(x, y) is None


def test_room_of_method_and_numbering_corners():
    env = make()
    assert env.room_of(1, 1) == 1 and env.room_of(7, 1) == 2
    assert env.room_of(7, 7) == 3 and env.room_of(1, 7) == 4
    assert env.room_of(0, 0) is None and env.room_of(4, 4) is None


def reachable(env: FourRoomsEnv, start) -> set:
    """Cells reachable from ``start`` through empty/overlappable cells (doors block)."""
    seen, todo = {start}, deque([start])
    while todo:
        x, y = todo.popleft()
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            p = (x + dx, y + dy)
            cell = env.grid.get(*p)
            if p in seen or not (cell is None or cell.can_overlap() or isinstance(cell, Key)):
                continue
            seen.add(p)
            todo.append(p)
    return seen


def test_locked_target_walls_and_door():
    env = make("locked_room", "target", seed=4)
    d = doorways(3)
    door = env.grid.get(*d["2-3"])
    assert isinstance(door, Door) and door.is_locked and not door.is_open
    assert isinstance(env.grid.get(*d["4-1"]), Wall)
    assert env.grid.get(*d["1-2"]) is None and env.grid.get(*d["3-4"]) is None
    key = env.grid.get(*env.key_pos)
    assert isinstance(key, Key) and key.color == door.color
    # with the door shut, the upper rooms and the lower rooms are disconnected
    up = reachable(env, room_cells(1, 3)[0])
    assert set(room_cells(2, 3)) <= up
    assert not (up & (set(room_cells(3, 3)) | set(room_cells(4, 3))))


@pytest.mark.parametrize("task,variant", [("alt_goal", "source"), ("alt_goal", "target"), ("locked_room", "source")])
def test_open_variants_have_all_doorways_open_and_no_key_or_door(task, variant):
    env = make(task, variant, seed=2)
    for p in doorways(3).values():
        assert env.grid.get(*p) is None
    types = {c.type for c in env.grid.grid if c is not None}
    assert types == {"wall", "goal"}
    assert env.key_pos is None


# ----------------------------------------------------------------------------------------------
# action mask
# ----------------------------------------------------------------------------------------------


def test_mask_forward_masked_iff_wall_in_front():
    env = make()
    place(env, (1, 2), LEFT_DIR)  # outer wall at (0, 2)
    m = env.action_mask()
    assert not m[FORWARD] and m[LEFT] and m[RIGHT]
    place(env, (3, 2), RIGHT_DIR)  # doorway (4, 2) in front: open
    assert env.action_mask()[FORWARD]
    place(env, (3, 1), RIGHT_DIR)  # central wall (4, 1) in front
    assert not env.action_mask()[FORWARD]


def test_mask_forward_valid_facing_goal_and_pickup_invalid():
    env = make(seed=7)
    gx, gy = env.goal_pos
    # find a free neighbour cell of the goal inside the grid
    for d, (dx, dy) in enumerate(((1, 0), (0, 1), (-1, 0), (0, -1))):
        p = (gx - dx, gy - dy)
        if env.grid.get(*p) is None:
            place(env, p, d)
            break
    m = env.action_mask()
    assert m[FORWARD] and not m[PICKUP] and not m[TOGGLE]


def test_mask_pickup_only_facing_key_and_toggle_only_facing_door():
    env = make("locked_room", "target", seed=1)
    # move the key to a known place: (2, 2) in room 1, agent at (1, 2) facing right
    env.grid.set(*env.key_pos, None)
    if env.grid.get(1, 2) is not None or env.grid.get(2, 2) is not None:
        pytest.skip("layout collision")
    env.put_obj(Key(fr.DOOR_COLOR), 2, 2)
    env.invalidate_obs_cache()
    place(env, (1, 2), RIGHT_DIR)
    m = env.action_mask()
    assert m[PICKUP] and m[FORWARD] and not m[TOGGLE]
    place(env, (1, 2), UP_DIR)  # facing empty cell (1, 1)
    m = env.action_mask()
    assert not m[PICKUP] and not m[TOGGLE]
    # facing the locked door from room 2
    dx, dy = doorways(3)["2-3"]
    place(env, (dx, dy - 1), DOWN_DIR)
    m = env.action_mask()
    assert m[TOGGLE] and not m[PICKUP] and m[FORWARD]  # a door is not a wall


def test_mask_drop_and_done_always_masked_and_rules_hold_on_trajectories():
    rng = np.random.default_rng(0)
    for task, variant in TASKS:
        env = FourRoomsEnv(task=task, variant=variant, room_size=2, max_steps=40)
        _, info = env.reset(seed=11)
        for _ in range(400):
            np.testing.assert_array_equal(info["action_mask"], expected_mask(env))
            np.testing.assert_array_equal(info["action_mask"], env.action_mask())
            assert info["action_mask"].dtype == bool and info["action_mask"].shape == (7,)
            assert not info["action_mask"][DROP] and not info["action_mask"][DONE]
            a = rng.choice(np.flatnonzero(info["action_mask"]))
            _, _, term, trunc, info = env.step(a)
            if term or trunc:
                _, info = env.reset()


# ----------------------------------------------------------------------------------------------
# goal / start / key placement
# ----------------------------------------------------------------------------------------------


def episode_starts(task, variant, n, **kw):
    env = FourRoomsEnv(task=task, variant=variant, **kw)
    out = []
    for s in range(n):
        env.reset(seed=s)
        out.append(
            dict(goal=env.goal_pos, goal_room=env.room_of(*env.goal_pos), agent=tuple(env.agent_pos),
                 agent_room=env.room_of(*env.agent_pos), key=env.key_pos, dir=env.agent_dir)
        )
        assert isinstance(env.grid.get(*env.goal_pos), Goal)
        assert env.goal_room == env.room_of(*env.goal_pos)
    return out


def test_alt_goal_source_goal_always_in_room1_all_cells():
    eps = episode_starts("alt_goal", "source", 200)
    assert {e["goal_room"] for e in eps} == {1}
    assert {e["goal"] for e in eps} == set(room_cells(1, 3))


def test_alt_goal_target_goal_room1_or_room3_half_half():
    eps = episode_starts("alt_goal", "target", 600)
    rooms = Counter(e["goal_room"] for e in eps)
    assert set(rooms) == {1, 3}
    assert 0.42 < rooms[1] / 600 < 0.58
    assert {e["goal"] for e in eps} == set(room_cells(1, 3)) | set(room_cells(3, 3))


@pytest.mark.parametrize("variant", ["source", "target"])
def test_locked_room_goal_in_lower_rooms_agent_in_upper(variant):
    eps = episode_starts("locked_room", variant, 300)
    assert {e["goal_room"] for e in eps} == {3, 4}
    assert {e["agent_room"] for e in eps} == {1, 2}
    assert {e["dir"] for e in eps} == {0, 1, 2, 3}


def test_alt_goal_default_start_any_room_and_never_on_goal():
    eps = episode_starts("alt_goal", "target", 300)
    assert {e["agent_room"] for e in eps} == {1, 2, 3, 4}
    assert all(e["agent"] != e["goal"] for e in eps)


def test_custom_start_rooms():
    eps = episode_starts("locked_room", "target", 100, start_rooms=[3, 4])
    assert {e["agent_room"] for e in eps} == {3, 4}
    eps = episode_starts("alt_goal", "source", 100, start_rooms=[1])
    assert {e["agent_room"] for e in eps} == {1}
    assert all(e["agent"] != e["goal"] for e in eps)


def test_key_in_upper_rooms_not_on_agent():
    eps = episode_starts("locked_room", "target", 300)
    assert {room_of(*e["key"], 3) for e in eps} == {1, 2}
    assert all(e["key"] != e["agent"] for e in eps)
    # every upper cell is used
    assert {e["key"] for e in eps} == set(room_cells(1, 3)) | set(room_cells(2, 3))


# ----------------------------------------------------------------------------------------------
# familiarity, reward, termination
# ----------------------------------------------------------------------------------------------


def test_familiar_alt_goal_is_goal_in_room1():
    env = FourRoomsEnv(task="alt_goal", variant="target")
    seen = set()
    for s in range(40):
        _, info = env.reset(seed=s)
        assert info["familiar"] == (env.goal_room == 1)
        seen.add(info["familiar"])
        _, _, _, _, info = env.step(LEFT)
        assert info["familiar"] == (env.goal_room == 1)
    assert seen == {True, False}
    env = FourRoomsEnv(task="alt_goal", variant="source")
    assert all(env.reset(seed=s)[1]["familiar"] for s in range(20))


def test_familiar_locked_room_source_always_true():
    env = FourRoomsEnv(task="locked_room", variant="source")
    _, info = env.reset(seed=0)
    assert info["familiar"] is True
    for _ in range(20):
        _, _, _, _, info = env.step(env.np_random.integers(3))
        assert info["familiar"] is True


def key_scenario(seed=5):
    """Locked target with the key at (2, 2), agent at (1, 2) facing it."""
    env = make("locked_room", "target", seed=seed)
    env.grid.set(*env.key_pos, None)
    for p in [(1, 2), (2, 2)]:
        assert env.grid.get(*p) is None
    env.put_obj(Key(fr.DOOR_COLOR), 2, 2)
    env.key_pos = (2, 2)
    env.invalidate_obs_cache()
    place(env, (1, 2), RIGHT_DIR)
    return env


def test_familiar_flips_after_key_pickup_and_door_unlocks():
    env = key_scenario()
    assert env.is_familiar() is False
    obs, r, term, trunc, info = env.step(PICKUP)
    assert info["familiar"] is True and r == 0.0 and not term
    assert isinstance(env.carrying, Key) and env.grid.get(2, 2) is None
    np.testing.assert_array_equal(obs, full_obs_reference(env))
    # walk to the door: put the agent above it facing down, toggle opens it
    dx, dy = doorways(3)["2-3"]
    place(env, (dx, dy - 1), DOWN_DIR)
    obs, _, _, _, info = env.step(TOGGLE)
    door = env.grid.get(dx, dy)
    assert door.is_open and not door.is_locked
    assert info["familiar"] is True and info["action_mask"][TOGGLE]
    np.testing.assert_array_equal(obs, full_obs_reference(env))
    assert obs[dx, dy, 0] == OBJECT_TO_IDX["door"] and obs[dx, dy, 2] == 0  # open
    env.step(FORWARD)
    assert tuple(env.agent_pos) == (dx, dy)


def test_locked_door_blocks_without_key():
    env = make("locked_room", "target", seed=3)
    dx, dy = doorways(3)["2-3"]
    place(env, (dx, dy - 1), DOWN_DIR)
    env.step(TOGGLE)
    assert env.grid.get(dx, dy).is_locked
    env.step(FORWARD)
    assert tuple(env.agent_pos) == (dx, dy - 1)


def test_reward_exactly_one_at_goal_late_in_episode():
    env = make(seed=9)
    for _ in range(60):
        env.step(LEFT)
    gx, gy = env.goal_pos
    p = (gx + 1, gy) if env.grid.get(gx + 1, gy) is None else (gx - 1, gy)
    place(env, p, LEFT_DIR if p[0] > gx else RIGHT_DIR)
    obs, r, term, trunc, info = env.step(FORWARD)
    assert r == 1.0 and isinstance(r, float)
    assert term and not trunc and info["success"] is True
    assert tuple(env.agent_pos) == (gx, gy)


def test_minigrid_reward_is_minigrids_own_formula():
    """reward: minigrid pays MiniGridEnv._reward(), 1 - 0.9 * step_count / max_steps, at the goal."""
    env = make(seed=9, reward="minigrid", max_steps=100)
    for _ in range(59):
        env.step(LEFT)
    gx, gy = env.goal_pos
    p = (gx + 1, gy) if env.grid.get(gx + 1, gy) is None else (gx - 1, gy)
    place(env, p, LEFT_DIR if p[0] > gx else RIGHT_DIR)
    _, r, term, _, info = env.step(FORWARD)  # step 60 of 100
    assert term and info["success"] is True
    assert r == MiniGridEnv._reward(env) == 1 - 0.9 * (60 / 100) and isinstance(r, float)
    env = make(seed=9, reward="minigrid", max_steps=100)
    _, r, _, _, _ = env.step(LEFT)
    assert r == 0.0


def test_no_reward_elsewhere_and_truncation_at_max_steps():
    env = make(max_steps=5, seed=1)
    for t in range(1, 6):
        _, r, term, trunc, info = env.step(LEFT)
        assert r == 0.0 and not term and info["success"] is False
        assert trunc == (t == 5)


# ----------------------------------------------------------------------------------------------
# observations and equivalence with minigrid
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("task,variant", TASKS)
def test_full_obs_equals_fullyobs_encoding_on_random_trajectories(task, variant):
    """Including unmasked actions (drop, toggle, pickup anywhere) that edit the grid."""
    env = FourRoomsEnv(task=task, variant=variant, room_size=2, max_steps=60)
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    for _ in range(600):
        np.testing.assert_array_equal(obs, full_obs_reference(env))
        obs, _, term, trunc, _ = env.step(int(rng.integers(7)))
        if term or trunc:
            obs, _ = env.reset()


def test_agent_view_obs_is_minigrid_image():
    env = FourRoomsEnv(task="locked_room", variant="target", observation="agent_view")
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (7, 7, 3) and obs.shape == (7, 7, 3) and obs.dtype == np.uint8
    rng = np.random.default_rng(0)
    for _ in range(50):
        np.testing.assert_array_equal(obs, MiniGridEnv.gen_obs(env)["image"])
        obs, _, term, trunc, _ = env.step(int(rng.integers(3)))
        if term or trunc:
            obs, _ = env.reset()


@pytest.mark.parametrize("task,variant", TASKS)
def test_step_matches_minigrid_step(task, variant):
    """Our integer step and minigrid's own MiniGridEnv.step give the same transitions."""
    ours = FourRoomsEnv(task=task, variant=variant, room_size=2, max_steps=50)
    ref = FourRoomsEnv(task=task, variant=variant, room_size=2, max_steps=50)
    ours.reset(seed=5)
    ref.reset(seed=5)
    rng = np.random.default_rng(2)
    for _ in range(500):
        a = int(rng.integers(7))
        o1, r1, t1, u1, _ = ours.step(a)
        o2, r2, t2, u2, _ = MiniGridEnv.step(ref, a)
        ref.invalidate_obs_cache()
        o2 = ref.gen_obs()
        np.testing.assert_array_equal(o1, o2)
        assert (r1, t1, u1) == (r2, t2, u2)
        assert tuple(ours.agent_pos) == tuple(int(v) for v in ref.agent_pos)
        assert ours.agent_dir == ref.agent_dir
        assert type(ours.carrying) is type(ref.carrying)
        if t1 or u1:
            ours.reset()
            ref.reset()


# ----------------------------------------------------------------------------------------------
# batched env
# ----------------------------------------------------------------------------------------------


ENGINES = ["native", "minigrid"]


@pytest.mark.parametrize("engine", ENGINES)
def test_batched_satisfies_protocol_shapes_dtypes(engine):
    env = make_batched(FourRoomsConfig(task="locked_room", variant="target", num_envs=4, engine=engine), seed=0)
    assert isinstance(env, BatchedEnv)
    assert env.num_envs == 4 and env.num_actions == 7
    assert env.obs_shape == (9, 9, 3) and env.obs_dtype == np.uint8
    obs, info = env.reset()
    assert obs.shape == (4, 9, 9, 3) and obs.dtype == np.uint8
    assert info["action_mask"].shape == (4, 7) and info["action_mask"].dtype == bool
    assert info["familiar"].shape == (4,) and info["familiar"].dtype == bool
    np.testing.assert_array_equal(info["episode_step"], 0)
    obs, rew, term, trunc, info = env.step(np.zeros(4, dtype=np.int64))
    assert rew.dtype == np.float32 and term.dtype == bool and trunc.dtype == bool
    assert info["final_obs"].shape == (4, 9, 9, 3)
    assert set(info["episode"]) >= {"return", "length", "success"}
    np.testing.assert_array_equal(info["episode_step"], 1)
    env.set_global_step(12345)
    env.close()
    agent_view = make_batched(FourRoomsConfig(task="alt_goal", num_envs=2, observation="agent_view", engine=engine), seed=0)
    assert agent_view.obs_shape == (7, 7, 3) and agent_view.reset()[0].shape == (2, 7, 7, 3)


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("task,variant", TASKS)
def test_batched_matches_single_envs_with_autoreset(task, variant, engine):
    """Copy i behaves as FourRoomsEnv reset(seed=seed+i), then same-step autoreset."""
    max_steps = 60 if (task, variant) == ("locked_room", "target") else 12
    cfg = FourRoomsConfig(task=task, variant=variant, num_envs=3, room_size=2, max_steps=max_steps, engine=engine)
    seed = 100
    benv = make_batched(cfg, seed)
    refs = [FourRoomsEnv(cfg) for _ in range(3)]
    obs, info = benv.reset()
    ref_out = [e.reset(seed=seed + i) for i, e in enumerate(refs)]
    np.testing.assert_array_equal(obs, np.stack([o for o, _ in ref_out]))
    np.testing.assert_array_equal(info["familiar"], [i["familiar"] for _, i in ref_out])
    rng = np.random.default_rng(0)
    returns = np.zeros(3)
    n_done = n_success = 0
    for _ in range(600):
        actions = np.array([rng.choice(np.flatnonzero(m)) for m in info["action_mask"]])
        obs, rew, term, trunc, info = benv.step(actions)
        for i, e in enumerate(refs):
            o, r, t, u, inf = e.step(actions[i])
            returns[i] += r
            assert rew[i] == r and term[i] == t and trunc[i] == u
            if t or u:
                n_done += 1
                n_success += t
                np.testing.assert_array_equal(info["final_obs"][i], o)
                assert info["episode"]["return"][i] == returns[i]
                assert info["episode"]["length"][i] == e.step_count
                assert info["episode"]["success"][i] == float(t)
                assert info["success"][i] == t
                returns[i] = 0
                o, inf = e.reset()
                assert info["episode_step"][i] == 0
            else:
                assert info["episode_step"][i] == e.step_count
            np.testing.assert_array_equal(obs[i], o)
            np.testing.assert_array_equal(info["action_mask"][i], inf["action_mask"])
            assert info["familiar"][i] == inf["familiar"]
    assert n_done > 10 and n_success > 0


def rollout(env: BatchedEnv, steps: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    obs, info = env.reset()
    frames = [obs]
    for _ in range(steps):
        actions = np.array([rng.choice(np.flatnonzero(m)) for m in info["action_mask"]])
        obs, rew, term, trunc, info = env.step(actions)
        frames += [obs, rew, term, trunc, info["familiar"]]
    return frames


@pytest.mark.parametrize("engine", ENGINES)
def test_batched_determinism_under_seed(engine):
    cfg = FourRoomsConfig(task="alt_goal", variant="target", num_envs=4, max_steps=20, engine=engine)
    a = rollout(make_batched(cfg, 7), 120)
    b = rollout(make_batched(cfg, 7), 120)
    c = rollout(make_batched(cfg, 8), 120)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert any(not np.array_equal(x, y) for x, y in zip(a, c))


@pytest.mark.parametrize("engine", ENGINES)
def test_batched_reset_seeds_once_then_continues_rng(engine):
    cfg = FourRoomsConfig(task="alt_goal", variant="target", num_envs=2, engine=engine)
    e1, e2 = make_batched(cfg, 3), make_batched(cfg, 3)
    first, _ = e1.reset()
    second, _ = e1.reset()
    assert not np.array_equal(first, second)
    np.testing.assert_array_equal(e2.reset()[0], first)
    np.testing.assert_array_equal(e2.reset()[0], second)
    # an explicit seed re-seeds copy i with seed + i
    np.testing.assert_array_equal(e1.reset(seed=3)[0], first)
    single = FourRoomsEnv(cfg)
    np.testing.assert_array_equal(single.reset(seed=4)[0], first[1])


# ----------------------------------------------------------------------------------------------
# config and registration
# ----------------------------------------------------------------------------------------------


def test_config_defaults_and_descriptions():
    cfg = FourRoomsConfig(task="alt_goal")
    assert (cfg.family, cfg.variant, cfg.num_envs, cfg.room_size, cfg.max_steps, cfg.observation) == (
        "minigrid", "source", 8, 3, 100, "full")
    assert (cfg.reward, cfg.engine) == ("constant", "native")
    assert cfg.start_rooms is None and cfg.resolved_start_rooms() == (1, 2, 3, 4)
    assert FourRoomsConfig(task="locked_room").resolved_start_rooms() == (1, 2)
    assert all(f.description for f in FourRoomsConfig.model_fields.values())
    assert FourRoomsConfig(task="locked_room", variant="target").env_id == "EBTL/minigrid-locked_room-target-v0"


@pytest.mark.parametrize(
    "kwargs",
    [
        {"task": "alt_goal", "colour": "red"},  # unknown key
        {"task": "maze"},
        {},  # task is required
        {"task": "alt_goal", "variant": "both"},
        {"task": "alt_goal", "room_size": 1},
        {"task": "alt_goal", "room_size": 9},
        {"task": "alt_goal", "num_envs": 0},
        {"task": "alt_goal", "max_steps": 0},
        {"task": "alt_goal", "observation": "pixels"},
        {"task": "alt_goal", "start_rooms": [5]},
        {"task": "alt_goal", "start_rooms": []},
        {"task": "alt_goal", "start_rooms": [1, 1]},
        {"task": "alt_goal", "family": "overcooked"},
        {"task": "alt_goal", "reward": "sparse"},
        {"task": "alt_goal", "engine": "gpu"},
    ],
)
def test_config_validation_errors(kwargs):
    with pytest.raises(ValidationError):
        FourRoomsConfig(**kwargs)


def test_env_kwargs_build_and_override_config():
    with pytest.raises(ValidationError):
        FourRoomsEnv(task="alt_goal", bogus=1)
    base = FourRoomsConfig(task="alt_goal", room_size=2)
    env = FourRoomsEnv(base, variant="target")
    assert env.config.variant == "target" and env.config.room_size == 2 and base.variant == "source"


def test_registered_ids_and_reimport():
    for (task, variant), env_id in ENV_IDS.items():
        assert env_id in gym.registry
        env = gym.make(env_id)
        obs, info = env.reset(seed=0)
        assert env.unwrapped.task == task and env.unwrapped.variant == variant
        assert obs.shape == (9, 9, 3) and env.observation_space.contains(obs)
        assert "action_mask" in info and "familiar" in info
        env.close()
    fr.register_envs()  # what a re-import runs: guarded, no error on a second registration
    fr.register_envs()
    env = gym.make("EBTL/minigrid-alt_goal-target-v0", room_size=2, max_steps=7)
    assert env.unwrapped.width == 7 and env.unwrapped.max_steps == 7
    env.close()
