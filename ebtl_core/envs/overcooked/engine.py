"""The batched Overcooked engine: N copies, all state in numpy arrays ``[N, ...]``, the transition a
handful of table look-ups (no Python loop over copies in ``step``)."""
from __future__ import annotations

from typing import Any

import numpy as np

from ebtl_core.envs.overcooked.config import OvercookedConfig
from ebtl_core.envs.overcooked.layouts import _FIXED_START, _FIXED_STATIONS, get_layout, obs_size
from ebtl_core.envs.overcooked.rules import (
    _COUNTER_ONEHOT,
    _DISH_ON_COUNTER,
    _EMPTY,
    _FULL,
    _NCODE,
    _NFULL,
    _NHELD,
    _NOTHING,
    _NPART,
    _NPS,
    _PARTIAL,
    _STATION_CODE,
    DIRECTIONS,
    EV_DELIVER_RIGHT,
    EV_DELIVER_WRONG,
    EV_DROP_DISH,
    EV_PICK_DISH,
    EV_TAKE_DISH,
    HELD_NAMES,
    INGREDIENTS,
    NUM_ACTIONS,
    NUM_COUNTER_CHANNELS,
    R_DISH,
    STATION_NAMES,
    _code,
    _pot_comp,
    _tables,
    _tail_table,
)


def _parse_held(held) -> int:
    if isinstance(held, (int, np.integer)):
        if not 0 <= held < _NHELD:
            raise ValueError(f"held code out of range: {held}")
        return int(held)
    if isinstance(held, str):
        if held in ("nothing", "none", ""):
            return 0
        if held in INGREDIENTS:
            return 1 + INGREDIENTS.index(held)
        if held == "dish":
            return 4
        if held.endswith("_soup") and held[:-5] in INGREDIENTS:
            comp = [0, 0, 0]
            comp[INGREDIENTS.index(held[:-5])] = 3
            return 5 + _FULL.index(tuple(comp))
        raise ValueError(f"unknown held item {held!r}")
    comp = tuple(int(x) for x in held)  # soup contents (onion, tomato, fish)
    return 5 + _FULL.index(comp)


def _dir_index(facing) -> int:
    if isinstance(facing, str):
        return DIRECTIONS.index(facing)
    return int(facing)


_REC_BUF = 64  # recipe draws buffered per copy (refilled from the copy's own generator)


class OvercookedBatched:
    """N Overcooked copies behind the :class:`~ebtl_core.envs.base.BatchedEnv` protocol.

    All copies reset together and episodes have a fixed length, so the copies stay in lockstep
    (``info["episode_step"]`` is the same for all of them). Same-step autoreset: on the last step of an
    episode ``obs`` is already the next episode's first observation and ``info["final_obs"]`` the last
    one of the finished episode (``info["final_obs"] is obs`` on steps where no copy is done).

    Randomness is per copy: copy i draws from its own generator seeded with
    ``SeedSequence(seed, spawn_key=(copy_offset + i,))``, so copy i of a batched env equals a one-copy
    env built with ``copy_offset=i`` and the same seed, step for step. ``reset()`` without a seed
    continues the generators (the first one uses the construction seed); ``reset(seed)`` reseeds.

    Shaping clock: ``global_step`` (set by :meth:`set_global_step`) advances by ``num_envs`` per step;
    the shaped rewards of a step use the clock's value before that step.
    """

    def __init__(self, config: OvercookedConfig, seed: int | None = None, copy_offset: int = 0):
        self.config = config
        self.layout = get_layout(config.layout)
        lay = self.layout
        self.num_envs: int = config.num_envs
        self.num_actions: int = NUM_ACTIONS
        self.obs_shape: tuple[int, ...] = (obs_size(config.layout),)
        self.obs_dtype: np.dtype = np.dtype(np.float32)
        self.copy_offset = int(copy_offset)
        n, F, Q = self.num_envs, lay.num_floor, lay.num_counters
        self._F, self._Q = F, Q
        self._recipe_ids = np.array([INGREDIENTS.index(r) for r in config.recipes], np.intp)
        src = config.source_recipes if config.source_recipes is not None else config.recipes
        fam = np.array([ing in src for ing in INGREDIENTS], bool)
        self._familiar_of_code = fam[np.arange(_NCODE) % 3]
        self._stations = [s for s in STATION_NAMES if s not in INGREDIENTS or s in config.ingredients]
        self._station_codes = np.array([_STATION_CODE[s] for s in self._stations], np.intp)
        cidx = {cell: i for i, cell in enumerate(lay.counters)}
        fixed = _FIXED_STATIONS[config.layout]
        self._fixed_cells = np.array([cidx[fixed[s]] for s in self._stations], np.intp)
        self._fixed_start = lay.floor.index(_FIXED_START[config.layout])
        self._t = _tables()
        self._tail = _tail_table()
        self._eye_floor = np.eye(F, dtype=np.float32)
        # floor index -> the agent's (x, y) = (col, row) cell, and facing (0 up, 1 down, 2 left, 3 right)
        # -> the BatchedEnv code (0 right, 1 down, 2 left, 3 up): info["agent_cell"] / ["agent_dir"]
        self._floor_xy = np.array([(c, r) for r, c in lay.floor], np.int64).reshape(F, 2)
        self._floor_xy.setflags(write=False)
        self._dir_code = np.array([3, 1, 2, 0], np.int64)
        self._inv_ct = 1.0 / config.cook_time if config.cook_time > 0 else 0.0
        self._tcol = F + NUM_COUNTER_CHANNELS * Q + 4 + 5 + 3  # pot timer feature
        self._ar = np.arange(n)
        mask = np.ones((n, NUM_ACTIONS), bool)
        mask.setflags(write=False)
        self._mask = mask
        # state
        self._pos = np.zeros(n, np.intp)
        self._facing = np.zeros(n, np.intp)
        self._code = np.zeros(n, np.intp)  # (held * 30 + pot_state) * 3 + recipe
        self._timer = np.zeros(n, np.intp)
        self._counter = np.full((n, Q + 1), _NOTHING, np.intp)  # last column: "no counter"
        self._counter_feat = np.zeros((n, NUM_COUNTER_CHANNELS * Q), np.float32)
        self._n_dish = np.zeros(n, np.intp)  # dishes lying on counters
        self._t_ep = 0
        self._global_step = 0
        self._ret = np.zeros(n, np.float64)
        self._stats = np.zeros((n, 3), np.float64)  # sparse return, correct, wrong deliveries
        self._episode = self._episode_dict(np.zeros(n), np.zeros(n), np.zeros((n, 3)))
        self._rec_buf = np.zeros((n, _REC_BUF), np.intp)
        self._rec_ptr = np.zeros(n, np.intp)
        self._seed(seed)
        self._needs_reset = True

    # ---- seeding and resets ----------------------------------------------------------------------

    def _seed(self, seed: int | None) -> None:
        entropy = np.random.SeedSequence(seed).entropy
        self._gens = [
            np.random.Generator(
                np.random.PCG64(np.random.SeedSequence(entropy, spawn_key=(self.copy_offset + i,)))
            )
            for i in range(self.num_envs)
        ]
        for i in range(self.num_envs):
            self._refill_recipes(i)

    def _refill_recipes(self, i: int) -> None:
        self._rec_buf[i] = self._recipe_ids[self._gens[i].integers(0, len(self._recipe_ids), _REC_BUF)]
        self._rec_ptr[i] = 0

    def _draw_resets(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The new episodes of ``rows``, drawn from their generators: (station cells [R, m], start
        floor index, facing, recipe id)."""
        F, Q = self._F, self._Q
        u = np.stack([self._gens[i].random(Q + 3) for i in rows])
        m = len(self._stations)
        if self.config.randomize_positions:
            cells = np.argsort(u[:, :Q], axis=1)[:, :m]
            pos = np.minimum((u[:, Q] * F).astype(np.intp), F - 1)
            facing = np.minimum((u[:, Q + 1] * 4).astype(np.intp), 3)
        else:
            cells = np.broadcast_to(self._fixed_cells, (len(rows), m))
            pos = np.full(len(rows), self._fixed_start, np.intp)
            facing = np.zeros(len(rows), np.intp)
        R = len(self._recipe_ids)
        recipe = self._recipe_ids[np.minimum((u[:, Q + 2] * R).astype(np.intp), R - 1)]
        return cells, pos, facing, recipe

    def _reset_rows(self, rows: np.ndarray) -> None:
        Q = self._Q
        cells, pos, facing, recipe = self._draw_resets(rows)
        self._counter[rows, :Q] = _EMPTY
        self._counter[rows[:, None], cells] = self._station_codes
        self._pos[rows] = pos
        self._facing[rows] = facing
        self._code[rows] = recipe  # nothing held, empty pot
        self._timer[rows] = 0
        self._n_dish[rows] = 0
        self._refresh_counter_feat(rows)
        self._ret[rows] = 0.0
        self._stats[rows] = 0.0

    def _refresh_counter_feat(self, rows) -> None:
        self._counter_feat[rows] = _COUNTER_ONEHOT[self._counter[rows, : self._Q]].reshape(len(rows), -1)

    def _observe(self) -> np.ndarray:
        obs = np.concatenate(
            (self._eye_floor[self._pos], self._counter_feat, self._tail[self._facing, self._code]),
            axis=1,
        )
        obs[:, self._tcol] = self._timer * self._inv_ct
        return obs

    def _state_info(self) -> dict[str, Any]:
        return {
            "action_mask": self._mask,
            "familiar": self._familiar_of_code[self._code],
            "episode_step": np.full(self.num_envs, self._t_ep, np.int64),
            "agent_cell": self._floor_xy.take(self._pos, axis=0),  # take: ~3x faster than [pos] on [F, 2]
            "agent_dir": self._dir_code[self._facing],
        }

    @staticmethod
    def _episode_dict(ret, length, stats) -> dict[str, np.ndarray]:
        return {
            "return": np.asarray(ret, np.float64).copy(),
            "length": np.asarray(length, np.float64).copy(),
            "sparse_return": stats[:, 0].copy(),
            "correct_deliveries": stats[:, 1].copy(),
            "wrong_deliveries": stats[:, 2].copy(),
        }

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None:
            self._seed(seed)
        self._reset_rows(self._ar)
        self._t_ep = 0
        self._needs_reset = False
        return self._observe(), self._state_info()

    # ---- step ------------------------------------------------------------------------------------

    def step(self, actions: np.ndarray):
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions)
        if a.shape != (self.num_envs,):
            a = a.reshape(self.num_envs)
        if a.dtype != np.intp:
            if a.dtype.kind not in "iu":
                raise TypeError(f"actions must be integers, got {a.dtype}")
            a = a.astype(np.intp)
        if a.view(np.uintp).max() >= NUM_ACTIONS:  # one reduction catches < 0 and > 5
            raise IndexError(f"actions must lie in [0, {NUM_ACTIONS}), got {a.tolist()}")
        lay, T, ar = self.layout, self._t, self._ar
        pos, facing = self._pos, self._facing
        k = lay.face[pos, facing, a]  # counter index interacted with (Q = none)
        self._pos = lay.move[pos, a]
        self._facing = lay.turn[facing, a]
        counter = self._counter
        idx = counter[ar, k] * _NCODE + self._code
        self._code = code = T.next_code[idx]
        counter[ar, k] = T.new_obj[idx]
        factor = self._shaping_factor()
        reward = T.shaped[idx] * np.float32(factor)
        timer = self._timer * T.t_mul[idx] + T.t_add[idx]
        self._timer = timer
        rare = np.flatnonzero(T.rare[idx])
        if rare.size:
            self._rare_events(rare, idx[rare], k[rare], reward, factor)
        if self.config.cook_time > 0:
            done_now = np.flatnonzero(T.cooking_after[idx] & (timer >= self.config.cook_time))
        else:
            done_now = np.flatnonzero(T.cooking_after[idx])
        if done_now.size:
            code[done_now] += _NFULL * 3  # cooking -> done
        self._ret += reward
        self._global_step += self.num_envs
        self._t_ep += 1
        obs = self._observe()
        if self._t_ep >= self.config.episode_length:
            truncated = np.ones(self.num_envs, bool)
            final_obs = obs
            self._episode = self._episode_dict(
                self._ret, np.full(self.num_envs, self._t_ep), self._stats
            )
            self._reset_rows(ar)
            self._t_ep = 0
            obs = self._observe()
        else:
            truncated = np.zeros(self.num_envs, bool)
            final_obs = obs
        info = self._state_info()
        info["final_obs"] = final_obs
        info["episode"] = self._episode
        return obs, reward, np.zeros(self.num_envs, bool), truncated, info

    def _rare_events(self, rows, idx, k, reward, factor) -> None:
        """Events that touch more than the faced cell: dishes on counters and deliveries."""
        ev = self._t.event[idx]
        # a dish from the dispenser only earns R_DISH when no dish lies on any counter
        useless = rows[(ev == EV_PICK_DISH) & (self._n_dish[rows] > 0)]
        reward[useless] -= np.float32(R_DISH * factor)
        for e, delta in ((EV_DROP_DISH, 1), (EV_TAKE_DISH, -1)):
            sel = ev == e
            if sel.any():
                r = rows[sel]
                self._n_dish[r] += delta
                self._counter_feat[r, NUM_COUNTER_CHANNELS * k[sel] + (_DISH_ON_COUNTER - 1)] = (
                    1.0 if delta > 0 else 0.0
                )
        deliver = (ev == EV_DELIVER_RIGHT) | (ev == EV_DELIVER_WRONG)
        if deliver.any():
            d = rows[deliver]
            right = ev[deliver] == EV_DELIVER_RIGHT
            reward[d] += self._t.sparse[idx[deliver]]
            self._stats[d, 0] += self._t.sparse[idx[deliver]]
            self._stats[d, 1] += right
            self._stats[d, 2] += ~right
            ptr = self._rec_ptr[d]
            new_recipe = self._rec_buf[d, ptr]
            self._code[d] += new_recipe - self._code[d] % 3
            self._rec_ptr[d] = ptr + 1
            for i in d[ptr + 1 >= _REC_BUF]:
                self._refill_recipes(int(i))

    def _shaping_factor(self) -> float:
        h = self.config.shaping_horizon
        if h <= 0:
            return 0.0
        return max(0.0, 1.0 - self._global_step / h)

    def set_global_step(self, step: int) -> None:
        """Set the shaping clock: the number of training env-steps done so far (all copies)."""
        self._global_step = int(step)

    @property
    def global_step(self) -> int:
        return self._global_step

    def close(self) -> None:
        pass

    # ---- inspection and test helpers ---------------------------------------------------------------

    def copy_state(self, i: int) -> dict[str, Any]:
        """A readable snapshot of copy ``i`` (cells are (row, col))."""
        lay = self.layout
        code = int(self._code[i])
        held, ps, recipe = code // 3 // _NPS, code // 3 % _NPS, code % 3
        stations, dishes = {}, []
        inv = {v: s for s, v in _STATION_CODE.items()}
        for q, cell in enumerate(lay.counters):
            c = int(self._counter[i, q])
            if c in inv:
                stations[inv[c]] = cell
            elif c == _DISH_ON_COUNTER:
                dishes.append(cell)
        comp = _pot_comp(ps)
        return {
            "agent": lay.floor[int(self._pos[i])],
            "facing": DIRECTIONS[int(self._facing[i])],
            "held": HELD_NAMES[held],
            "held_code": held,
            "recipe": INGREDIENTS[recipe],
            "pot": {INGREDIENTS[j]: comp[j] for j in range(3)},
            "pot_cooking": _NPART <= ps < _NPART + _NFULL,
            "pot_done": ps >= _NPART + _NFULL,
            "pot_timer": int(self._timer[i]),
            "stations": stations,
            "dishes_on_counters": dishes,
            "episode_step": self._t_ep,
        }

    def set_copy_state(
        self,
        i: int,
        *,
        agent: tuple[int, int] | None = None,
        facing: str | int | None = None,
        held: str | int | tuple[int, int, int] | None = None,
        pot: tuple[int, int, int] | None = None,
        pot_timer: int | None = None,
        recipe: str | None = None,
        stations: dict[str, tuple[int, int]] | None = None,
        dishes_on_counters: list[tuple[int, int]] | None = None,
    ) -> np.ndarray:
        """Overwrite parts of copy ``i``'s state (tests, debugging); returns the new observation batch.

        ``pot`` is the contents (onion, tomato, fish); a full pot is cooking with ``pot_timer`` steps
        done (default 0) and is done once ``pot_timer >= cook_time``. ``stations`` moves the named
        stations (a station already on the target cell swaps places); ``dishes_on_counters`` replaces
        the dishes lying on counters.
        """
        if self._needs_reset:
            raise RuntimeError("call reset() before set_copy_state()")
        lay = self.layout
        code = int(self._code[i])
        h, ps, rec = code // 3 // _NPS, code // 3 % _NPS, code % 3
        if agent is not None:
            self._pos[i] = lay.floor.index(tuple(agent))
        if facing is not None:
            self._facing[i] = _dir_index(facing)
        if held is not None:
            h = _parse_held(held)
        if recipe is not None:
            rec = INGREDIENTS.index(recipe)
        if pot is not None or pot_timer is not None:
            comp = tuple(int(x) for x in pot) if pot is not None else _pot_comp(ps)
            timer = int(pot_timer) if pot_timer is not None else 0
            if sum(comp) < 3:
                ps, timer = _PARTIAL.index(comp), 0
            else:
                j = _FULL.index(comp)
                timer = min(timer, self.config.cook_time)
                ps = _NPART + j + (_NFULL if timer >= self.config.cook_time else 0)
            self._timer[i] = timer
        self._code[i] = _code(h, ps, rec)
        cidx = {cell: q for q, cell in enumerate(lay.counters)}
        if stations:
            for name, cell in stations.items():
                code_s = _STATION_CODE[name]
                where = np.flatnonzero(self._counter[i, : self._Q] == code_s)
                if where.size == 0:
                    raise ValueError(f"station {name!r} is not in this kitchen")
                q_new = cidx[tuple(cell)]
                q_old = int(where[0])
                self._counter[i, q_old], self._counter[i, q_new] = self._counter[i, q_new], code_s
                if self._counter[i, q_old] == _DISH_ON_COUNTER:
                    self._counter[i, q_old] = _EMPTY
        if dishes_on_counters is not None:
            row = self._counter[i, : self._Q]
            row[row == _DISH_ON_COUNTER] = _EMPTY
            for cell in dishes_on_counters:
                q = cidx[tuple(cell)]
                if row[q] != _EMPTY:
                    raise ValueError(f"cell {cell} holds a station")
                row[q] = _DISH_ON_COUNTER
        self._n_dish[i] = int(np.sum(self._counter[i, : self._Q] == _DISH_ON_COUNTER))
        self._refresh_counter_feat(np.array([i]))
        return self._observe()

    def observe(self) -> tuple[np.ndarray, dict[str, Any]]:
        """The current observation batch and state info (no step taken)."""
        return self._observe(), self._state_info()

    # ---- state (checkpoints) -----------------------------------------------------------------------

    #: the per-copy state arrays, all ``[N, ...]``
    _STATE_ARRAYS = ("_pos", "_facing", "_code", "_timer", "_counter", "_counter_feat", "_n_dish", "_ret", "_stats",
                     "_rec_buf", "_rec_ptr")

    def state_dict(self) -> dict[str, Any]:
        """The complete dynamic state as plain data (numpy arrays, ints, bools, lists and dicts; no
        objects): every copy's arrays, the buffered recipe draws, each copy's generator state, the
        episode step, the shaping clock and the last finished episode's statistics.
        :meth:`load_state_dict` on a fresh env of the same config continues from it step for step."""
        return {
            "num_envs": self.num_envs,
            "copy_offset": self.copy_offset,
            "arrays": {name: getattr(self, name).copy() for name in self._STATE_ARRAYS},
            "episode": {k: v.copy() for k, v in self._episode.items()},
            "episode_step": int(self._t_ep),
            "global_step": int(self._global_step),
            "needs_reset": bool(self._needs_reset),
            "generators": [g.bit_generator.state for g in self._gens],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` into this env (built from the same config)."""
        if state["num_envs"] != self.num_envs or len(state["generators"]) != self.num_envs:
            raise ValueError(f"state of {state['num_envs']} copies does not fit an env of {self.num_envs}")
        arrays = {}
        for name in self._STATE_ARRAYS:
            cur, new = getattr(self, name), np.asarray(state["arrays"][name])
            if new.shape != cur.shape:
                raise ValueError(f"state array {name} of shape {new.shape} does not fit this env's {cur.shape}")
            arrays[name] = np.array(new, dtype=cur.dtype)
        for name, value in arrays.items():
            setattr(self, name, value)
        self._episode = {k: np.array(v, dtype=np.float64) for k, v in state["episode"].items()}
        self.copy_offset = int(state["copy_offset"])
        self._t_ep = int(state["episode_step"])
        self._global_step = int(state["global_step"])
        self._needs_reset = bool(state["needs_reset"])
        gens = []
        for st in state["generators"]:
            bit_generator = getattr(np.random, st["bit_generator"])()
            bit_generator.state = st
            gens.append(np.random.Generator(bit_generator))
        self._gens = gens


def make_batched(config: OvercookedConfig, seed: int) -> OvercookedBatched:
    """The batched env for ``config``; copy i draws from ``SeedSequence(seed, spawn_key=(i,))``."""
    return OvercookedBatched(config, seed=seed)
