"""The four-room tasks as a native batched engine: one step is a few dozen numpy operations over all
N copies, and it returns exactly what :class:`~ebtl_core.envs.fourrooms.reference.FourRoomsBatched` (the
minigrid reference) returns for the same config and seed.

State, per copy (leading dimension N; a cell is the flat index ``x * side + y``, i.e. the x-major
layout of ``grid.encode()``):

* ``_enc``  uint8 ``[N, S, 3]``: the grid's encoding (cells ``0 .. side*side-1``) followed, for the
  egocentric view only, by four constant slots (a wall, an unseen cell, an empty cell, the key) that
  the view gathers from; ``_kind`` uint8 ``[N*S]``: what each cell holds (the codes below);
* the agent's cell, direction, step count, whether it carries the key, the episode's goal and key
  cells, the running return, and each copy's own ``np.random.Generator``.

What is drawn and in which order (goal room, goal cell, start room, start cell, direction, key cell)
is exactly :meth:`FourRoomsEnv._gen_grid`'s, from each copy's generator seeded as gymnasium seeds it
(``reset(seed)``: copy i from ``seed + i``), so episodes agree draw for draw. Episode generation is a
Python loop over the copies that reset this step (resets are rare); the step itself has no loop.

The egocentric view (``observation: agent_view``) is a gather through a table built once per
geometry with minigrid's own ``gen_obs_grid``: what the agent sees depends only on its cell, its
direction and whether the locked-target door is open (walls and closed doors are the only
occluders; the goal and the key are see-through).

``state_dict()`` writes, and ``load_state_dict()`` reads, the format of ``FourRoomsBatched`` (one
``FourRoomsEnv.state_dict()`` per copy), so a checkpoint resumes on either engine.
"""
from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from minigrid.core.constants import COLOR_TO_IDX, OBJECT_TO_IDX

from . import draws
from .config import FourRoomsConfig
from .geometry import (AGENT_CODE, DOOR_COLOR, FACING_DOOR, FACING_KEY, FACING_OTHER, FACING_WALL, MASKS, NUM_ACTIONS,
                       doorways, grid_side, mission_alt_goal, mission_locked_room, room_cells)
from .reference import FourRoomsEnv

__all__ = ["FourRoomsNative"]

# cell kinds (_kind); a door's three states are three kinds
EMPTY, WALL, GOAL, KEY, DOOR_OPEN, DOOR_CLOSED, DOOR_LOCKED = range(7)
#: grid.encode() of each kind (type, colour, state)
KIND_ENC = np.array(
    [
        (OBJECT_TO_IDX["empty"], 0, 0),
        (OBJECT_TO_IDX["wall"], COLOR_TO_IDX["grey"], 0),
        (OBJECT_TO_IDX["goal"], COLOR_TO_IDX["green"], 0),
        (OBJECT_TO_IDX["key"], COLOR_TO_IDX[DOOR_COLOR], 0),
        (OBJECT_TO_IDX["door"], COLOR_TO_IDX[DOOR_COLOR], 0),
        (OBJECT_TO_IDX["door"], COLOR_TO_IDX[DOOR_COLOR], 1),
        (OBJECT_TO_IDX["door"], COLOR_TO_IDX[DOOR_COLOR], 2),
    ],
    dtype=np.uint8,
)
#: the action-mask row of the kind in front of the agent (appendix A.1.1)
KIND_MASK = MASKS[[FACING_OTHER, FACING_WALL, FACING_OTHER, FACING_KEY, FACING_DOOR, FACING_DOOR,
                     FACING_DOOR]]
#: minigrid's can_overlap: forward moves onto empty cells, the goal and open doors
CAN_OVERLAP = np.array([True, False, True, False, True, False, False])
#: [action * 8 + kind in front]: 0 stay, 1 move (forward, can_overlap), 2 move onto the goal (terminates)
MOVE = np.zeros(NUM_ACTIONS * 8, dtype=np.int64)
MOVE[2 * 8:2 * 8 + 7] = CAN_OVERLAP
MOVE[2 * 8 + GOAL] = 2
# small rows as single items: gathering them beats fancy-indexing [k, width] rows
_V3, _V16 = np.dtype((np.void, 3)), np.dtype((np.void, 16))
_KIND_MASK_V7 = np.ascontiguousarray(KIND_MASK).view(np.dtype((np.void, NUM_ACTIONS))).reshape(-1)
#: Door.toggle: [kind, carrying the key] -> kind (locked opens only with the key; others flip)
TOGGLED = np.array([[k, k] for k in range(7)], dtype=np.uint8)
TOGGLED[DOOR_OPEN] = DOOR_CLOSED
TOGGLED[DOOR_CLOSED] = DOOR_OPEN
TOGGLED[DOOR_LOCKED] = (DOOR_LOCKED, DOOR_OPEN)
#: direction change of each action (left -1, right +1, the rest 0)
TURN = np.array([-1, 1, 0, 0, 0, 0, 0], dtype=np.int64)
#: the full observation's agent cell per direction: (agent, red, direction)
AGENT_ENC = np.array([(AGENT_CODE[0], AGENT_CODE[1], d) for d in range(4)], dtype=np.uint8)
_AGENT_V3 = AGENT_ENC.view(_V3).reshape(4)
VIEW = 7  # minigrid's agent_view_size (FourRoomsEnv uses the default)
VIEW_AGENT = (VIEW // 2) * VIEW + VIEW - 1  # flat index of the agent's own cell (x 3, y 6) in the view


def _template(room_size: int, locked: bool) -> np.ndarray:
    """Kinds of the empty layout (walls, doorways, the locked target's door and walled doorway), [side*side]."""
    side = grid_side(room_size)
    c = room_size + 1
    kind = np.full((side, side), EMPTY, dtype=np.uint8)  # [x, y]
    kind[[0, -1], :] = WALL
    kind[:, [0, -1]] = WALL
    kind[c, :] = WALL
    kind[:, c] = WALL
    doors = doorways(room_size)
    for x, y in doors.values():
        kind[x, y] = EMPTY
    if locked:
        kind[doors["2-3"]] = DOOR_LOCKED
        kind[doors["4-1"]] = WALL
    return kind.reshape(-1)


@functools.lru_cache(maxsize=None)
def _view_table(room_size: int, locked: bool) -> np.ndarray:
    """Where each cell of the egocentric view comes from, ``[side*side * 4 * 2, 49]`` indexed by
    ``(cell * 4 + direction) * 2 + door_open``: a grid cell, or one of the constant slots
    ``side*side + (0 wall outside the grid, 1 unseen, 2 the agent's own cell, empty)``.

    Built with minigrid's ``gen_obs_grid`` on a grid whose every cell holds an object of the right
    occlusion (walls; the door open or closed; see-through markers elsewhere), so that the view's
    slicing, rotation and ``process_vis`` are minigrid's own; objects are followed by identity."""
    from minigrid.core.grid import Grid
    from minigrid.core.world_object import Door, Goal, Wall

    side = grid_side(room_size)
    wh = side * side
    kind = _template(room_size, locked)
    env = FourRoomsEnv(task="locked_room" if locked else "alt_goal", variant="target" if locked else "source",
                       room_size=room_size, observation="agent_view")
    table = np.full((wh * 4 * 2, VIEW * VIEW), wh + 1, dtype=np.int64)
    for door_open in (0, 1):
        grid = Grid(side, side)
        where: dict[int, int] = {}
        for cell in range(wh):
            x, y = divmod(cell, side)
            if kind[cell] == WALL:
                obj = Wall()
            elif kind[cell] == DOOR_LOCKED:
                obj = Door(DOOR_COLOR, is_open=bool(door_open), is_locked=not door_open)
            else:
                obj = Goal()  # any see-through object: goal and key do not occlude
            grid.set(x, y, obj)
            where[id(obj)] = cell
        env.grid, env.carrying = grid, None
        for cell in range(wh):
            if kind[cell] == WALL or (kind[cell] == DOOR_LOCKED and not door_open):
                continue  # the agent never stands there
            for d in range(4):
                env.agent_pos, env.agent_dir = divmod(cell, side), d
                view, vis = env.gen_obs_grid()
                row = table[(cell * 4 + d) * 2 + door_open]
                for i in range(VIEW):
                    for j in range(VIEW):
                        if not vis[i, j]:
                            continue  # stays "unseen"
                        obj = view.get(i, j)
                        if obj is None:  # the agent's own cell (what it carries goes there)
                            row[i * VIEW + j] = wh + 2
                        else:
                            row[i * VIEW + j] = where.get(id(obj), wh)  # unknown: a wall outside the grid
                assert row[VIEW_AGENT] == wh + 2
    return table


class FourRoomsNative:
    """N four-room copies stepped with array operations (:class:`~ebtl_core.envs.base.BatchedEnv`).

    The same contract and the same data as :class:`~ebtl_core.envs.fourrooms.FourRoomsBatched`:
    same-step autoreset with ``info["final_obs"]``; ``reset(seed)`` seeds copy i with ``seed + i``;
    ``reset()`` without a seed uses the construction seed on the first call and afterwards continues
    each copy's generator. Actions outside 0..6 are refused; masked actions are executed with
    minigrid's semantics, as the reference does.
    """

    def __init__(self, config: FourRoomsConfig, seed: int | None = None):
        self.config = config
        n = self.num_envs = int(config.num_envs)
        r = config.room_size
        side = self._side = grid_side(r)
        wh = self._wh = side * side
        self._task, self._variant = config.task, config.variant
        self._locked = config.task == "locked_room" and config.variant == "target"
        self._full = config.observation == "full"
        self._minigrid_reward = config.reward == "minigrid"
        self._max_steps = int(config.max_steps)
        self.obs_shape: tuple[int, ...] = (side, side, 3) if self._full else (VIEW, VIEW, 3)
        self.obs_dtype: np.dtype = np.dtype(np.uint8)
        self.num_actions: int = NUM_ACTIONS
        self._seed = seed
        self._seeded = False
        self._ready = False  # every copy has an episode (after the first reset)
        self._mission = mission_alt_goal() if config.task == "alt_goal" else mission_locked_room()

        # geometry: the layout's kinds and encoding, plus the view's constant slots
        self._template_kind = _template(r, self._locked)
        stride = self._stride = wh if self._full else wh + 4
        kind = np.full(stride, WALL, dtype=np.uint8)
        kind[:wh] = self._template_kind
        enc = np.zeros((stride, 3), dtype=np.uint8)
        enc[:wh] = KIND_ENC[self._template_kind]
        if not self._full:
            enc[wh] = KIND_ENC[WALL]  # outside the grid
            enc[wh + 2] = KIND_ENC[EMPTY]  # the agent's own cell, empty-handed
            enc[wh + 3] = KIND_ENC[KEY]  # ... carrying the key (unseen, wh + 1, stays 0)
            self._view = _view_table(r, self._locked)
        self._row_kind, self._row_enc = kind, enc
        self._kind = np.tile(kind, n)  # [N * stride]
        self._enc = np.tile(enc, (n, 1, 1))  # [N, stride, 3]
        self._enc2 = self._enc.reshape(n * stride, 3)
        self._enc2v = self._enc2.view(_V3).reshape(n * stride)
        self._base = np.arange(n, dtype=np.int64) * stride
        self._rows = np.arange(n, dtype=np.int64)
        self._delta = np.array([side, 1, -side, -1], dtype=np.int64)  # minigrid's DIR_TO_VEC in cells
        xy = np.full((stride, 2), -1, dtype=np.int64)
        xy[:wh] = np.stack(np.divmod(np.arange(wh), side), axis=1)
        self._xy_v16 = xy.view(_V16).reshape(stride)
        self._rows_wh = self._rows * wh
        self._rooms = {k: [x * side + y for x, y in room_cells(k, r)] for k in (1, 2, 3, 4)}
        self._upper = self._rooms[1] + self._rooms[2]  # where the key may lie (room 1's cells, then room 2's)
        # the free cells of a room once the goal (or, for the key, the agent) stands on one, in order
        self._room_without = {g: [c for c in cells if c != g] for cells in self._rooms.values() for g in cells}
        self._upper_without = {a: [c for c in self._upper if c != a] for a in self._upper}
        self._start_rooms = config.resolved_start_rooms()
        dx, dy = doorways(r)["2-3"]
        self._door = dx * side + dy

        self._cell = np.zeros(n, dtype=np.int64)
        self._dir = np.zeros(n, dtype=np.int64)
        self._steps = np.zeros(n, dtype=np.int64)
        self._carrying = np.zeros(n, dtype=bool)
        self._goal = np.zeros(n, dtype=np.int64)
        self._goal_room = np.zeros(n, dtype=np.int64)
        self._key_pos = np.full(n, -1, dtype=np.int64)  # where the key was placed (the reference's key_pos)
        self._returns = np.zeros(n, dtype=np.float64)
        self._rngs: list[np.random.Generator | None] = [None] * n
        self._rng_seeds: list[int | None] = [None] * n
        self._draw: list[Any] = [None] * n  # draw(k) == int(copy's generator.integers(k)) (see draws.bounded)

    # ---- episodes ---------------------------------------------------------------------------------

    def _set_rng(self, i: int, rng: np.random.Generator | None, seed: int | None) -> None:
        self._rngs[i], self._rng_seeds[i] = rng, seed
        if rng is None:
            self._draw[i] = None
        elif draws.fast_draws_exact():
            c = rng.bit_generator.ctypes
            self._draw[i] = functools.partial(draws.bounded, c.next_uint32, c.state)
        else:
            self._draw[i] = functools.partial(draws.integers, rng.integers)

    def _start_episodes(self, rows: list[int]) -> None:
        """New episodes in the copies ``rows`` (drawn by :meth:`_draw_episodes`, written into the state)."""
        self._write_episodes(rows, *self._draw_episodes(rows))

    def _draw_episodes(self, rows: list[int]) -> tuple[list[int], ...]:
        """FourRoomsEnv._gen_grid for each copy in ``rows``: the same draws, in the same order, from
        each copy's generator. Returns the goal cells, goal rooms, start cells, directions, key cells."""
        goals, goal_rooms, cells, dirs, keys = [], [], [], [], []
        alt, source, locked = self._task == "alt_goal", self._variant == "source", self._locked
        rooms, start_rooms, n_start = self._rooms, self._start_rooms, len(self._start_rooms)
        without, upper, upper_without = self._room_without, self._upper, self._upper_without
        draws = self._draw
        for i in rows:
            draw = draws[i]
            if draw is None:  # gymnasium's lazy np_random: a generator from fresh entropy
                self._set_rng(i, *seeding.np_random())
                draw = draws[i]
            if alt:
                goal_room = 1 if source else (1 if draw(2) == 0 else 3)
            else:
                goal_room = 3 + draw(2)
            room = rooms[goal_room]
            goal = room[draw(len(room))]
            start_room = start_rooms[draw(n_start)]
            free = without[goal] if start_room == goal_room else rooms[start_room]  # empty cells of the room
            cell = free[draw(len(free))]
            dirs.append(draw(4))
            if locked:  # the upper rooms' empty cells but the agent's (the goal is in a lower room)
                free = upper_without.get(cell, upper)
                keys.append(free[draw(len(free))])
            goals.append(goal)
            goal_rooms.append(goal_room)
            cells.append(cell)
        return goals, goal_rooms, cells, dirs, keys

    def _write_episodes(self, rows: list[int], goals: list[int], goal_rooms: list[int], cells: list[int],
                        dirs: list[int], keys: list[int]) -> None:
        s, locked = self._stride, self._locked
        if len(rows) <= 4:  # scalar writes: cheaper than fancy indexing for a few rows
            for j, i in enumerate(rows):
                lo = i * s
                self._kind[lo:lo + s] = self._row_kind
                self._enc[i] = self._row_enc
                self._kind[lo + goals[j]] = GOAL
                self._enc[i, goals[j]] = KIND_ENC[GOAL]
                if locked:
                    self._kind[lo + keys[j]] = KEY
                    self._enc[i, keys[j]] = KIND_ENC[KEY]
                    self._key_pos[i] = keys[j]
                self._goal[i], self._goal_room[i] = goals[j], goal_rooms[j]
                self._cell[i], self._dir[i] = cells[j], dirs[j]
                self._steps[i] = 0
                self._carrying[i] = False
            return
        rows = np.asarray(rows, dtype=np.int64)
        goal, goal_room, cell, direction = np.array([goals, goal_rooms, cells, dirs], dtype=np.int64)
        kind2 = self._kind.reshape(self.num_envs, s)
        kind2[rows] = self._row_kind
        self._enc[rows] = self._row_enc
        kind2[rows, goal] = GOAL
        self._enc[rows, goal] = KIND_ENC[GOAL]
        if locked:
            key = np.array(keys, dtype=np.int64)
            kind2[rows, key] = KEY
            self._enc[rows, key] = KIND_ENC[KEY]
            self._key_pos[rows] = key
        self._goal[rows], self._goal_room[rows] = goal, goal_room
        self._cell[rows], self._dir[rows] = cell, direction
        self._steps[rows] = 0
        self._carrying[rows] = False

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is None and not self._seeded:
            seed = self._seed
        if seed is not None:
            for i in range(self.num_envs):
                self._set_rng(i, *seeding.np_random(seed + i))  # what gymnasium's reset does
        self._start_episodes(range(self.num_envs))
        self._seeded = self._seeded or seed is not None
        self._ready = True
        self._returns[:] = 0.0
        return self._observe(), self._state_info()

    # ---- step ---------------------------------------------------------------------------------------

    def _actions(self, actions) -> np.ndarray:
        a = np.asarray(actions).reshape(self.num_envs)
        if a.dtype != np.int64:
            if a.dtype.kind not in "iufb":
                raise ValueError(f"actions must be integers 0..6, got an array of dtype {a.dtype}")
            a = a.astype(np.int64)
        if np.count_nonzero(a.view(np.uint64) >= NUM_ACTIONS):  # negatives wrap to huge values
            bad = a[(a < 0) | (a >= NUM_ACTIONS)]
            raise ValueError(f"actions must be in 0..{NUM_ACTIONS - 1} (minigrid's actions), got {bad[:5].tolist()}")
        return a

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._ready:
            raise RuntimeError("FourRoomsNative.step() before reset(): call reset() first")
        n = self.num_envs
        a = self._actions(actions)
        steps = self._steps
        steps += 1
        cell, d = self._cell, self._dir
        front = cell + self._delta[d]
        gfront = self._base + front
        fk = self._kind[gfront]
        move = MOVE[a * 8 + fk]  # 0 stay, 1 forward onto a cell it may enter, 2 ... that is the goal
        self._cell = np.where(move, front, cell)
        terminated = move == 2
        self._dir = (d + TURN[a]) & 3
        if self._locked:
            self._act_on_objects(a, fk, gfront)
        truncated = steps >= self._max_steps
        done = terminated | truncated
        final_obs = np.zeros((n, *self.obs_shape), dtype=np.uint8)
        ep_return, ep_length, ep_success = episode = np.zeros((3, n), dtype=np.float32)
        if self._minigrid_reward:
            reward64 = np.where(terminated, 1 - 0.9 * (steps / self._max_steps), 0.0)  # MiniGridEnv._reward
            reward = reward64.astype(np.float32)
        else:
            reward64 = reward = terminated.astype(np.float32)  # exactly 1.0 (and 0.0): float32 holds it
        if np.count_nonzero(done):
            rows = np.flatnonzero(done)
            final_obs[rows] = self._observe(rows)
            returns = self._returns
            returns[rows] += reward64[rows]  # float64, as the reference sums Python floats
            episode[:, rows] = returns[rows], steps[rows], terminated[rows]
            returns[rows] = 0.0
            self._start_episodes(rows.tolist())
        info = self._state_info()
        info["final_obs"] = final_obs
        info["success"] = terminated
        info["episode"] = {"return": ep_return, "length": ep_length, "success": ep_success}
        return self._observe(), reward, terminated.copy(), truncated, info

    def _act_on_objects(self, a: np.ndarray, fk: np.ndarray, gfront: np.ndarray) -> None:
        """pickup, drop and toggle (only the locked target has a key and a door): the cell in front changes."""
        rows = np.flatnonzero(a >= 3)
        if not rows.size:
            return
        a, fk, carrying = a[rows], fk[rows], self._carrying[rows]
        pickup = rows[(a == 3) & (fk == KEY) & ~carrying]
        drop = rows[(a == 4) & (fk == EMPTY) & carrying]
        toggle = (a == 5) & (fk >= DOOR_OPEN)
        if pickup.size:
            self._set_cells(gfront[pickup], EMPTY)
            self._carrying[pickup] = True
        if drop.size:
            self._set_cells(gfront[drop], KEY)
            self._carrying[drop] = False
        if toggle.any():
            g = gfront[rows[toggle]]
            self._set_cells(g, TOGGLED[fk[toggle], carrying[toggle].view(np.uint8)])

    def _set_cells(self, g: np.ndarray, kinds) -> None:
        self._kind[g] = kinds
        self._enc2[g] = KIND_ENC[kinds]

    # ---- observation and info -----------------------------------------------------------------------

    def _observe(self, rows: np.ndarray | None = None) -> np.ndarray:
        """Observations of all copies (or of ``rows``), a fresh array."""
        cell, d = (self._cell, self._dir) if rows is None else (self._cell[rows], self._dir[rows])
        k = len(cell)
        if self._full:
            side = self._side
            obs = self._enc.copy() if rows is None else self._enc[rows]
            # the agent drawn on its cell: one set of 3-byte items (fancy-setting [k, 3] rows is slower)
            obs.reshape(-1).view(_V3)[self._rows_wh[:k] + cell] = _AGENT_V3[d]
            return obs.reshape(k, side, side, 3)
        base = self._base if rows is None else self._base[rows]
        t = (cell * 4 + d) * 2
        if self._locked:
            t += self._kind[base + self._door] == DOOR_OPEN
        idx = np.take(self._view, t, axis=0)
        if self._locked:
            idx[:, VIEW_AGENT] += self._carrying if rows is None else self._carrying[rows]  # the key slot
        idx += base[:, None]
        return np.take(self._enc2v, idx).view(np.uint8).reshape(k, VIEW, VIEW, 3)  # take: 2x fancy's speed here

    def _familiar(self) -> np.ndarray:
        if self._task == "alt_goal":
            return self._goal_room == 1
        if self._locked:
            return self._carrying.copy()
        return np.ones(self.num_envs, dtype=bool)

    def _state_info(self) -> dict[str, Any]:
        cell, d = self._cell, self._dir
        return {
            # rows of small tables gathered as single items (several times faster than [k, 7] fancy indexing)
            "action_mask": _KIND_MASK_V7[self._kind[self._base + cell + self._delta[d]]].view(bool).reshape(-1, 7),
            "familiar": self._familiar(),
            "episode_step": self._steps.copy(),
            "agent_cell": self._xy_v16[cell].view(np.int64).reshape(-1, 2),
            "agent_dir": d.copy(),
        }

    def observe(self) -> tuple[np.ndarray, dict[str, Any]]:
        """The current observation batch and state info (no step taken)."""
        if not self._ready:
            raise RuntimeError("FourRoomsNative.observe() before reset(): call reset() first")
        return self._observe(), self._state_info()

    def set_global_step(self, step: int) -> None:
        """No reward shaping in MiniGrid: nothing to do."""

    def close(self) -> None:
        """Nothing to release."""

    # ---- state (checkpoints): FourRoomsBatched's format ------------------------------------------------

    def _pos(self, cell: int) -> list[int]:
        x, y = divmod(int(cell), self._side)
        return [x, y]

    def _copy_state(self, i: int) -> dict[str, Any]:
        """What ``FourRoomsEnv.state_dict()`` returns for copy i."""
        rng = self._rngs[i]
        if not self._ready:
            state = _unreset_state(self.config)
        else:
            side, wh = self._side, self._wh
            kind = self._kind[i * self._stride:i * self._stride + wh]
            objects = []
            for cell in sorted(np.flatnonzero((kind != EMPTY) & (kind != WALL)).tolist(), key=lambda c: (c % side, c)):
                k = int(kind[cell])
                x, y = self._pos(cell)
                if k == GOAL:
                    obj = {"type": "goal", "color": "green", "init_pos": [x, y], "cur_pos": [x, y]}
                elif k == KEY:
                    obj = {"type": "key", "color": DOOR_COLOR, "init_pos": self._pos(self._key_pos[i]), "cur_pos": [x, y]}
                else:
                    obj = {"type": "door", "color": DOOR_COLOR, "init_pos": [x, y], "cur_pos": [x, y],
                           "is_open": k == DOOR_OPEN, "is_locked": k == DOOR_LOCKED}
                objects.append({"x": x, "y": y, **obj})
            grid = self._enc[i, :wh].reshape(side, side, 3).copy()
            carrying = None
            if self._carrying[i]:
                carrying = {"type": "key", "color": DOOR_COLOR, "init_pos": self._pos(self._key_pos[i]),
                            "cur_pos": [-1, -1]}
            state = {
                "grid": grid,
                "objects": objects,
                "agent_pos": self._pos(self._cell[i]),
                "agent_dir": int(self._dir[i]),
                "carrying": carrying,
                "step_count": int(self._steps[i]),
                "mission": self._mission,
                "goal_pos": self._pos(self._goal[i]),
                "goal_room": int(self._goal_room[i]),
                "key_pos": self._pos(self._key_pos[i]) if self._locked else None,
                "enc_cache": grid.copy() if self._full else None,  # the reference caches it for the full view only
            }
        state["np_random"] = None if rng is None else rng.bit_generator.state
        state["np_random_seed"] = None if self._rng_seeds[i] is None else int(self._rng_seeds[i])
        return state

    def state_dict(self) -> dict[str, Any]:
        """The state of all copies as plain data, in :meth:`FourRoomsBatched.state_dict`'s format."""
        return {
            "num_envs": self.num_envs,
            "seed": None if self._seed is None else int(self._seed),
            "seeded": bool(self._seeded),
            "returns": self._returns.copy(),
            "envs": [self._copy_state(i) for i in range(self.num_envs)],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state of this engine or of :class:`FourRoomsBatched` (built from the same config)."""
        n = self.num_envs
        if state["num_envs"] != n or len(state["envs"]) != n:
            raise ValueError(f"state of {state['num_envs']} copies does not fit an env of {n}")
        returns = np.asarray(state["returns"], dtype=np.float64)
        if returns.shape != (n,):
            raise ValueError(f"returns of shape {returns.shape} do not fit {n} copies")
        unreset = [st["step_count"] is None for st in state["envs"]]
        if any(unreset) and not all(unreset):
            raise ValueError("state mixes copies that were reset with copies that never were")
        ready = not unreset[0] if n else False
        parsed = [self._parse_copy(st) if ready else None for st in state["envs"]]  # validate before changing anything
        self._seed, self._seeded, self._ready = state["seed"], bool(state["seeded"]), ready
        self._returns = returns.copy()
        for i, (st, p) in enumerate(zip(state["envs"], parsed)):
            self._set_rng(i, None if st["np_random"] is None else draws.generator(st["np_random"]), st["np_random_seed"])
            if p is None:
                continue
            kind, cell, direction, steps, carrying, goal, goal_room, key_pos = p
            lo = i * self._stride
            self._kind[lo:lo + self._wh] = kind
            self._enc[i, :self._wh] = KIND_ENC[kind]
            self._cell[i], self._dir[i], self._steps[i], self._carrying[i] = cell, direction, steps, carrying
            self._goal[i], self._goal_room[i], self._key_pos[i] = goal, goal_room, key_pos

    def _parse_copy(self, st: dict[str, Any]) -> tuple:
        side = self._side
        enc = np.asarray(st["grid"])
        if enc.shape != (side, side, 3):
            raise ValueError(f"grid state of shape {enc.shape} does not fit this {side}x{side} env")
        enc = enc.reshape(-1, 3)
        codes = {tuple(int(v) for v in e): k for k, e in enumerate(KIND_ENC)}
        kind = np.empty(len(enc), dtype=np.uint8)
        for cell, e in enumerate(enc.tolist()):
            k = codes.get(tuple(e))
            if k is None:
                raise ValueError(f"grid cell {self._pos(cell)} holds {tuple(e)}, which no four-room task has")
            kind[cell] = k
        template = self._template_kind
        if (np.any((kind == WALL) != (template == WALL)) or np.any((kind >= DOOR_OPEN) != (template == DOOR_LOCKED))
                or (not self._locked and np.any(kind == KEY)) or np.count_nonzero(kind == GOAL) != 1):
            raise ValueError(f"grid state does not fit this env's layout ({self.config.task}/{self.config.variant}, "
                             f"room_size {self.config.room_size})")
        x, y = st["agent_pos"]
        carrying = st["carrying"] is not None
        if carrying and st["carrying"]["type"] != "key":
            raise ValueError(f"the agent carries a {st['carrying']['type']}; only the key can be carried here")
        key_pos = -1 if st["key_pos"] is None else int(st["key_pos"][0]) * side + int(st["key_pos"][1])
        gx, gy = st["goal_pos"]
        return (kind, int(x) * side + int(y), int(st["agent_dir"]), int(st["step_count"]), carrying,
                int(gx) * side + int(gy), int(st["goal_room"]), key_pos)

    # ---- inspection ---------------------------------------------------------------------------------

    @property
    def envs(self) -> list[FourRoomsEnv]:
        """The copies as :class:`FourRoomsEnv` objects rebuilt from the current state: a snapshot for
        inspection and rendering (``render_text``); changing them does not change this env."""
        out = []
        for i in range(self.num_envs):
            env = FourRoomsEnv(self.config)
            env.load_state_dict(self._copy_state(i))
            out.append(env)
        return out


@functools.lru_cache(maxsize=None)
def _unreset_template(config_json: str) -> dict[str, Any]:
    return FourRoomsEnv(FourRoomsConfig.model_validate_json(config_json)).state_dict()


def _unreset_state(config: FourRoomsConfig) -> dict[str, Any]:
    """``FourRoomsEnv.state_dict()`` of a copy never reset (a fresh copy of it)."""
    import copy
    return copy.deepcopy(_unreset_template(config.model_dump_json()))
