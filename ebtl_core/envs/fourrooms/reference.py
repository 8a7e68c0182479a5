"""The minigrid reference of the four-room tasks: :class:`FourRoomsEnv`, one gymnasium/minigrid env
(registered by ``ebtl_core.envs`` under the canonical task names, e.g. ``EBTL/minigrid-alt_goal-target-v0``),
and :class:`FourRoomsBatched`, the :class:`ebtl_core.envs.base.BatchedEnv` over N copies (a plain loop
with same-step autoreset): the reference the native engine (``native.py``) agrees with step for step."""
from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from minigrid.core.constants import COLOR_TO_IDX, OBJECT_TO_IDX
from minigrid.core.grid import Grid
from minigrid.core.mission import MissionSpace
from minigrid.core.world_object import Door, Goal, Key, Wall, WorldObj
from minigrid.minigrid_env import MiniGridEnv

from .config import FourRoomsConfig
from .draws import generator
from .geometry import (AGENT_CODE, DIRS, DOOR_COLOR, FACING_KIND, FACING_OTHER, MASKS, NUM_ACTIONS, doorways,
                       grid_side, mission_alt_goal, mission_locked_room, room_cells, room_of)


class FourRoomsEnv(MiniGridEnv):
    """One four-room env (reference implementation of a single copy).

    ``FourRoomsEnv(config)`` or ``FourRoomsEnv(task="alt_goal", variant="target", ...)``; keyword
    arguments given together with a config override its fields (that is how the registered ids set
    task/variant). ``render_mode`` is passed to minigrid, not to the config.

    Differences from a stock MiniGridEnv, all deliberate:

    * reward is exactly 1.0 on reaching the goal (not ``1 - 0.9 t/T``), 0 otherwise, unless
      ``config.reward`` is ``"minigrid"``;
    * the observation is an array (``observation_space`` is a Box), not minigrid's dict;
    * reset/step infos carry ``action_mask`` (bool (7,)), ``familiar`` (bool), and on step ``success``;
    * ``step`` re-implements ``MiniGridEnv.step`` with plain ints (same transitions, tested step for
      step against it) and keeps a cached ``grid.encode()`` that only the cell in front of the agent
      can change (pickup, drop, toggle). Code that edits ``self.grid`` directly afterwards must call
      :meth:`invalidate_obs_cache`.

    Episode generation draws, in this order, from ``self.np_random``: goal room, goal cell, start room,
    start cell, start direction, key cell (locked target only).
    """

    def __init__(self, config: FourRoomsConfig | None = None, *, render_mode: str | None = None, **kwargs: Any):
        if config is None:
            config = FourRoomsConfig(**kwargs)
        else:
            if isinstance(config, dict):
                config = FourRoomsConfig(**config)
            if kwargs:
                config = FourRoomsConfig(**{**config.model_dump(), **kwargs})
        self.config: FourRoomsConfig = config
        self.task: str = config.task
        self.variant: str = config.variant
        self.room_size: int = config.room_size
        self.start_rooms: tuple[int, ...] = config.resolved_start_rooms()
        self.doorways: dict[str, tuple[int, int]] = doorways(config.room_size)
        self._room_cells = {k: room_cells(k, config.room_size) for k in (1, 2, 3, 4)}
        self._locked = config.task == "locked_room" and config.variant == "target"
        self._full_obs = config.observation == "full"
        self._minigrid_reward = config.reward == "minigrid"
        side = grid_side(config.room_size)
        mission_func = mission_alt_goal if config.task == "alt_goal" else mission_locked_room
        super().__init__(
            mission_space=MissionSpace(mission_func=mission_func),
            grid_size=side,
            max_steps=config.max_steps,
            see_through_walls=False,
            agent_view_size=7,
            render_mode=render_mode,
            highlight=config.observation != "full",  # pictures shade the 7x7 view only where it is all the agent sees
        )
        shape = (side, side, 3) if self._full_obs else (self.agent_view_size, self.agent_view_size, 3)
        self.observation_space = spaces.Box(low=0, high=255, shape=shape, dtype=np.uint8)
        self.goal_pos: tuple[int, int] | None = None
        self.goal_room: int | None = None
        self.key_pos: tuple[int, int] | None = None  # where the key was placed (locked target)
        self.door_pos: tuple[int, int] | None = self.doorways["2-3"] if self._locked else None
        self._enc: np.ndarray | None = None  # cached grid.encode() (full observation only)

    # ---- geometry ---------------------------------------------------------------------------------

    def room_of(self, x: int, y: int) -> int | None:
        """Room number (1-4) of cell (x, y); None for walls and doorways."""
        return room_of(int(x), int(y), self.room_size)

    # ---- generation -------------------------------------------------------------------------------

    def _pick(self, seq: list) -> Any:
        return seq[int(self.np_random.integers(len(seq)))]

    def _gen_grid(self, width: int, height: int) -> None:
        self._enc = None
        r = self.room_size
        c = r + 1
        grid = Grid(width, height)
        self.grid = grid
        grid.wall_rect(0, 0, width, height)
        grid.vert_wall(c, 0)
        grid.horz_wall(0, c)
        for x, y in self.doorways.values():
            grid.set(x, y, None)
        if self._locked:
            dx, dy = self.doorways["2-3"]
            self.put_obj(Door(DOOR_COLOR, is_locked=True), dx, dy)
            wx, wy = self.doorways["4-1"]
            grid.set(wx, wy, Wall())

        # goal
        if self.task == "alt_goal":
            if self.variant == "source":
                goal_room = 1
            else:
                goal_room = 1 if int(self.np_random.integers(2)) == 0 else 3
        else:
            goal_room = 3 + int(self.np_random.integers(2))
        gx, gy = self._pick(self._room_cells[goal_room])
        self.put_obj(Goal(), gx, gy)
        self.goal_pos, self.goal_room = (gx, gy), goal_room

        # agent
        start_room = self._pick(list(self.start_rooms))
        free = [p for p in self._room_cells[start_room] if grid.get(*p) is None]
        self.agent_pos = self._pick(free)
        self.agent_dir = int(self.np_random.integers(4))

        # key
        self.key_pos = None
        if self._locked:
            upper = self._room_cells[1] + self._room_cells[2]
            free = [p for p in upper if grid.get(*p) is None and p != self.agent_pos]
            kx, ky = self._pick(free)
            self.put_obj(Key(DOOR_COLOR), kx, ky)
            self.key_pos = (kx, ky)

    def _reward(self) -> float:
        if self._minigrid_reward:
            return super()._reward()  # 1 - 0.9 * step_count / max_steps
        return 1.0

    # ---- observation, mask, labels -------------------------------------------------------------------

    def invalidate_obs_cache(self) -> None:
        """Forget the cached grid encoding (call after editing ``self.grid`` by hand)."""
        self._enc = None

    def _encoding(self) -> np.ndarray:
        if self._enc is None:
            self._enc = self.grid.encode()
        return self._enc

    def _update_enc_cell(self, x: int, y: int) -> None:
        if self._enc is not None:
            v = self.grid.get(x, y)
            self._enc[x, y] = (OBJECT_TO_IDX["empty"], 0, 0) if v is None else v.encode()

    def gen_obs(self) -> np.ndarray:  # type: ignore[override]
        """The observation array (minigrid's own gen_obs returns a dict; this returns its image, or
        the full-grid encoding)."""
        if not self._full_obs:
            return super().gen_obs()["image"]
        obs = self._encoding().copy()
        ax, ay = self.agent_pos
        obs[ax, ay] = (AGENT_CODE[0], AGENT_CODE[1], self.agent_dir)
        return obs

    def _write_obs(self, out: np.ndarray) -> None:
        """Write the current observation into ``out`` (a (H, W, 3) uint8 view)."""
        if not self._full_obs:
            out[...] = super().gen_obs()["image"]
            return
        out[...] = self._encoding()
        ax, ay = self.agent_pos
        out[ax, ay] = (AGENT_CODE[0], AGENT_CODE[1], self.agent_dir)

    def _facing_kind(self) -> int:
        ax, ay = self.agent_pos
        dx, dy = DIRS[self.agent_dir]
        grid = self.grid
        fwd = grid.grid[(ay + dy) * grid.width + ax + dx]
        if fwd is None:
            return FACING_OTHER
        return FACING_KIND.get(fwd.type, FACING_OTHER)

    def action_mask(self) -> np.ndarray:
        """Valid actions (bool (7,)) in the current state, appendix A.1.1 rules 1-5."""
        return MASKS[self._facing_kind()].copy()

    def is_familiar(self) -> bool:
        """Ground-truth familiarity of the current state to the source task.

        alt_goal: the goal is in Room 1. locked_room: target -- the agent carries the key (it has
        picked it up; drop is masked); source -- always True.
        """
        if self.task == "alt_goal":
            return self.goal_room == 1
        if not self._locked:
            return True
        return isinstance(self.carrying, Key)

    # ---- gymnasium API ------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, _ = super().reset(seed=seed, options=options)
        return obs, {"action_mask": self.action_mask(), "familiar": self.is_familiar()}

    def _step_core(self, action: int) -> tuple[float, bool, bool]:
        """Advance one step (``MiniGridEnv.step``'s transition with :meth:`_reward`); no observation."""
        self.step_count += 1
        reward = 0.0
        terminated = False
        ax, ay = self.agent_pos
        dx, dy = DIRS[self.agent_dir]
        fx, fy = ax + dx, ay + dy
        grid = self.grid
        fwd = grid.grid[fy * grid.width + fx]

        if action == 0:  # left
            self.agent_dir = (self.agent_dir - 1) % 4
        elif action == 1:  # right
            self.agent_dir = (self.agent_dir + 1) % 4
        elif action == 2:  # forward
            if fwd is None or fwd.can_overlap():
                self.agent_pos = (fx, fy)
            if fwd is not None and fwd.type == "goal":
                terminated = True
                reward = self._reward()
            if fwd is not None and fwd.type == "lava":
                terminated = True
        elif action == 3:  # pickup
            if fwd and fwd.can_pickup() and self.carrying is None:
                self.carrying = fwd
                fwd.cur_pos = np.array([-1, -1])
                grid.set(fx, fy, None)
                self._update_enc_cell(fx, fy)
        elif action == 4:  # drop
            if not fwd and self.carrying:
                grid.set(fx, fy, self.carrying)
                self.carrying.cur_pos = np.array((fx, fy))
                self.carrying = None
                self._update_enc_cell(fx, fy)
        elif action == 5:  # toggle
            if fwd:
                fwd.toggle(self, (fx, fy))
                self._update_enc_cell(fx, fy)
        elif action == 6:  # done
            pass
        else:
            raise ValueError(f"Unknown action: {action}")

        truncated = self.step_count >= self.max_steps
        if self.render_mode == "human":
            self.render()
        return reward, terminated, truncated

    def step(self, action):
        reward, terminated, truncated = self._step_core(int(action))
        info = {"action_mask": self.action_mask(), "familiar": self.is_familiar(), "success": terminated}
        return self.gen_obs(), reward, terminated, truncated, info

    # ---- state (checkpoints) ----------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """The dynamic state of this copy as plain data (numpy arrays, ints, strs, None, lists and dicts;
        no objects): the grid, the agent, what it carries, the step count, the episode's goal and key,
        the cached grid encoding and the state of ``np_random``. :meth:`load_state_dict` on a fresh env
        of the same config continues from it step for step."""
        grid = self.grid
        objects = []
        for y in range(grid.height):
            for x in range(grid.width):
                obj = grid.grid[y * grid.width + x]
                if obj is not None and not _plain_wall(obj):
                    objects.append({"x": x, "y": y, **_obj_state(obj)})
        rng = self._np_random
        return {
            "grid": grid.encode(),
            "objects": objects,
            "agent_pos": _pos(self.agent_pos),
            "agent_dir": None if self.agent_dir is None else int(self.agent_dir),
            "carrying": None if self.carrying is None else _obj_state(self.carrying),
            "step_count": int(self.step_count) if hasattr(self, "step_count") else None,
            "mission": self.mission,
            "goal_pos": _pos(self.goal_pos),
            "goal_room": None if self.goal_room is None else int(self.goal_room),
            "key_pos": _pos(self.key_pos),
            "enc_cache": None if self._enc is None else self._enc.copy(),
            "np_random": None if rng is None else rng.bit_generator.state,
            "np_random_seed": None if self._np_random_seed is None else int(self._np_random_seed),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` (taken from an env of the same config)."""
        enc = np.asarray(state["grid"])
        if enc.shape != (self.width, self.height, 3):
            raise ValueError(f"grid state of shape {enc.shape} does not fit this {self.width}x{self.height} env")
        grid = Grid(self.width, self.height)
        for x, y in zip(*np.nonzero(enc[:, :, 0] == OBJECT_TO_IDX["wall"])):  # walls: the encoding says it all
            grid.set(int(x), int(y), Wall(_COLOR_NAMES[int(enc[x, y, 1])]))
        for o in state["objects"]:
            grid.set(int(o["x"]), int(o["y"]), _obj_from_state(o))
        self.grid = grid
        self.agent_pos = None if state["agent_pos"] is None else tuple(state["agent_pos"])
        self.agent_dir = state["agent_dir"]
        self.carrying = None if state["carrying"] is None else _obj_from_state(state["carrying"])
        if state["step_count"] is None:
            self.__dict__.pop("step_count", None)
        else:
            self.step_count = int(state["step_count"])
        self.mission = state["mission"]
        self.goal_pos = None if state["goal_pos"] is None else tuple(state["goal_pos"])
        self.goal_room = state["goal_room"]
        self.key_pos = None if state["key_pos"] is None else tuple(state["key_pos"])
        self._enc = None if state["enc_cache"] is None else np.array(state["enc_cache"], dtype=np.uint8)
        self._np_random = None if state["np_random"] is None else generator(state["np_random"])
        self._np_random_seed = state["np_random_seed"]


_COLOR_NAMES = {v: k for k, v in COLOR_TO_IDX.items()}


def _pos(p) -> list[int] | None:
    return None if p is None else [int(p[0]), int(p[1])]


def _plain_wall(obj: WorldObj) -> bool:
    """A wall that ``grid.encode()`` describes completely (no positions recorded on it)."""
    return type(obj) is Wall and obj.init_pos is None and obj.cur_pos is None


def _obj_state(obj: WorldObj) -> dict[str, Any]:
    if obj.contains is not None:
        raise ValueError(f"cannot save a {obj.type} that contains another object")
    out = {"type": obj.type, "color": obj.color, "init_pos": _pos(obj.init_pos), "cur_pos": _pos(obj.cur_pos)}
    if isinstance(obj, Door):
        out["is_open"], out["is_locked"] = bool(obj.is_open), bool(obj.is_locked)
    return out


def _obj_from_state(state: dict[str, Any]) -> WorldObj:
    if state["type"] == "door":
        obj = Door(state["color"], is_open=state["is_open"], is_locked=state["is_locked"])
    else:
        obj = WorldObj.decode(OBJECT_TO_IDX[state["type"]], COLOR_TO_IDX[state["color"]], 0)
    obj.init_pos = None if state["init_pos"] is None else tuple(state["init_pos"])
    obj.cur_pos = None if state["cur_pos"] is None else tuple(state["cur_pos"])
    return obj


# --------------------------------------------------------------------------------------------------
# Batched env
# --------------------------------------------------------------------------------------------------


class FourRoomsBatched:
    """N :class:`FourRoomsEnv` copies behind the :class:`~ebtl_core.envs.base.BatchedEnv` protocol.

    Same-step autoreset: where ``terminated | truncated`` the returned ``obs`` row is the first
    observation of the next episode and ``info["final_obs"]`` holds the last one of the finished
    episode. ``reset(seed)`` seeds copy i with ``seed + i``; ``reset()`` without a seed uses the seed
    given at construction on the first call and afterwards continues each copy's RNG.
    """

    def __init__(self, config: FourRoomsConfig, seed: int | None = None):
        self.config = config
        self.num_envs: int = config.num_envs
        self.envs: list[FourRoomsEnv] = [FourRoomsEnv(config) for _ in range(config.num_envs)]
        self.obs_shape: tuple[int, ...] = tuple(self.envs[0].observation_space.shape)
        self.obs_dtype: np.dtype = np.dtype(np.uint8)
        self.num_actions: int = NUM_ACTIONS
        self._seed = seed
        self._seeded = False
        self._returns = np.zeros(self.num_envs, dtype=np.float64)
        self._idx = np.arange(self.num_envs)

    def _obs_batch(self) -> np.ndarray:
        envs = self.envs
        if envs[0]._full_obs:
            obs = np.stack([e._encoding() for e in envs])
            xs, ys, ds = zip(*[(e.agent_pos[0], e.agent_pos[1], e.agent_dir) for e in envs])
            idx = self._idx
            obs[idx, xs, ys, 0] = AGENT_CODE[0]
            obs[idx, xs, ys, 1] = AGENT_CODE[1]
            obs[idx, xs, ys, 2] = ds
            return obs
        return np.stack([e.gen_obs() for e in envs])

    def _state_info(self) -> dict[str, Any]:
        envs = self.envs
        return {
            "action_mask": MASKS[[e._facing_kind() for e in envs]],
            "familiar": np.array([e.is_familiar() for e in envs], dtype=bool),
            "episode_step": np.array([e.step_count for e in envs], dtype=np.int64),
            # the agent's (x, y) cell and facing (0 right, 1 down, 2 left, 3 up): per-cell heatmaps
            "agent_cell": np.array([e.agent_pos for e in envs], dtype=np.int64).reshape(len(envs), 2),
            "agent_dir": np.array([e.agent_dir for e in envs], dtype=np.int64),
        }

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is None and not self._seeded:
            seed = self._seed
        for i, env in enumerate(self.envs):
            env.reset(seed=None if seed is None else seed + i)
        self._seeded = self._seeded or seed is not None
        self._returns[:] = 0.0
        return self._obs_batch(), self._state_info()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        n = self.num_envs
        acts = np.asarray(actions).reshape(n).tolist()
        reward = np.zeros(n, dtype=np.float32)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        final_obs = np.zeros((n, *self.obs_shape), dtype=np.uint8)
        ep_return = np.zeros(n, dtype=np.float32)
        ep_length = np.zeros(n, dtype=np.float32)
        ep_success = np.zeros(n, dtype=np.float32)
        returns = self._returns
        for i, env in enumerate(self.envs):
            r, term, trunc = env._step_core(int(acts[i]))
            if r:
                reward[i] = r
                returns[i] += r
            if term or trunc:
                terminated[i] = term
                truncated[i] = trunc
                env._write_obs(final_obs[i])
                ep_return[i] = returns[i]
                ep_length[i] = env.step_count
                ep_success[i] = term
                returns[i] = 0.0
                MiniGridEnv.reset(env)  # continues this copy's RNG; skips the info dict
        info = self._state_info()
        info["final_obs"] = final_obs
        info["success"] = terminated.copy()
        info["episode"] = {"return": ep_return, "length": ep_length, "success": ep_success}
        return self._obs_batch(), reward, terminated, truncated, info

    def observe(self) -> tuple[np.ndarray, dict[str, Any]]:
        """The current observation batch and state info (no step taken)."""
        return self._obs_batch(), self._state_info()

    def set_global_step(self, step: int) -> None:
        """No reward shaping in MiniGrid: nothing to do."""

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def state_dict(self) -> dict[str, Any]:
        """The dynamic state of all copies as plain data (see :meth:`FourRoomsEnv.state_dict`) plus this
        wrapper's own: the construction seed, whether it has been used, the running episode returns."""
        return {
            "num_envs": self.num_envs,
            "seed": None if self._seed is None else int(self._seed),
            "seeded": bool(self._seeded),
            "returns": self._returns.copy(),
            "envs": [env.state_dict() for env in self.envs],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` into this env (built from the same config)."""
        if state["num_envs"] != self.num_envs or len(state["envs"]) != self.num_envs:
            raise ValueError(f"state of {state['num_envs']} copies does not fit an env of {self.num_envs}")
        self._seed = state["seed"]
        self._seeded = bool(state["seeded"])
        returns = np.asarray(state["returns"], dtype=np.float64)
        if returns.shape != self._returns.shape:
            raise ValueError(f"returns of shape {returns.shape} do not fit {self.num_envs} copies")
        self._returns = returns.copy()
        for env, st in zip(self.envs, state["envs"]):
            env.load_state_dict(st)
