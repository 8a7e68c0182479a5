"""The Overcooked engine on torch tensors on a device (:class:`OvercookedTorch`): the numpy engine's
transition, observation, rewards, infos and episodes, bit for bit, with every copy's state a tensor
on the device, for training with env, rollout and update on a GPU (``Runner(device="cuda")``).

The step has no host round trip: the rare events of the numpy engine's slow path (dishes on
counters, deliveries, the next recipe) are masked tensor updates over all copies. All copies reset
together at the end of an episode (fixed length), so episodes are drawn on the host, from each
copy's own numpy generator as in the numpy engine, once every ``episode_length`` steps.

Recipes after a delivery: the numpy engine keeps 64 buffered draws per copy and refills the buffer
from the copy's generator when it runs out. Here each episode starts with a device queue per copy:
the buffer's remaining draws, then as many future refills as an episode can use, drawn from a copy
of the generator (the real one stays where the numpy engine's is until the refills happen). At the
next episode boundary, or when the state is read (``state_dict``), the refills the copy actually
used are drawn from its real generator, in the numpy engine's order (refills before the next
episode's draws), so the generators and buffers are the numpy engine's again.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ebtl_core.envs.overcooked.config import OvercookedConfig
from ebtl_core.envs.overcooked.engine import _REC_BUF, OvercookedBatched
from ebtl_core.envs.overcooked.rules import (
    _COUNTER_ONEHOT,
    _DISH_ON_COUNTER,
    _EMPTY,
    _NCODE,
    _NFULL,
    _NOTHING,
    EV_DELIVER_RIGHT,
    EV_DELIVER_WRONG,
    EV_DROP_DISH,
    EV_PICK_DISH,
    EV_TAKE_DISH,
    NUM_ACTIONS,
    NUM_COUNTER_CHANNELS,
    R_DISH,
)


def _host(x) -> np.ndarray:
    return x.cpu().numpy() if hasattr(x, "cpu") else np.asarray(x)


class OvercookedTorch(OvercookedBatched):
    """:class:`OvercookedBatched` with its state and step on torch tensors on ``device``: the same
    observations (float32), rewards (float32), truncations, infos (masks, familiar labels, cells,
    facings, episode steps) and episode statistics (float64, as the numpy engine's), returned as
    tensors there. Actions may be a tensor (any device) or an array. ``state_dict()`` /
    ``load_state_dict()`` go through the numpy engine's arrays: the same format, interchangeable
    with it; so do ``observe``, ``copy_state`` and ``set_copy_state``."""

    def __init__(self, config: OvercookedConfig, seed: int | None = None, copy_offset: int = 0, device: Any = "cpu"):
        import torch

        super().__init__(config, seed, copy_offset)  # geometry, tables, generators; its arrays mirror the state
        self._torch = torch
        self.device = torch.device(device)

        def t(a, dtype=None):
            return torch.as_tensor(np.array(a), device=self.device, dtype=dtype)  # a copy: the tables are read-only

        T, lay, i64 = self._t, self.layout, torch.int64
        self._T = {
            "face": t(lay.face.reshape(-1), i64), "move": t(lay.move.reshape(-1), i64),
            "turn": t(lay.turn.reshape(-1), i64), "next_code": t(T.next_code, i64), "new_obj": t(T.new_obj, i64),
            "event": t(T.event, i64), "shaped": t(T.shaped), "sparse": t(T.sparse), "rare": t(T.rare),
            "t_mul": t(T.t_mul, i64), "t_add": t(T.t_add, i64), "cooking_after": t(T.cooking_after),
            "eye": t(self._eye_floor), "tail": t(self._tail.reshape(4 * _NCODE, -1)),
            "onehot": t(_COUNTER_ONEHOT), "familiar": t(self._familiar_of_code), "xy": t(self._floor_xy),
            "dir": t(self._dir_code), "mask": t(self._mask),
        }
        # a delivery takes at least one step: an episode uses at most episode_length queued recipes
        self._refills = -(-config.episode_length // _REC_BUF)
        self._queue_len = _REC_BUF * (self._refills + 1)
        self._to_device()

    # ---- host <-> device ----------------------------------------------------------------------------

    _MIRRORED = ("_pos", "_facing", "_code", "_timer", "_counter", "_counter_feat", "_n_dish", "_ret", "_stats")

    def _to_device(self) -> None:
        """The numpy arrays -> the device state (and a fresh recipe queue from the buffers)."""
        torch = self._torch
        for name in self._MIRRORED:
            a = getattr(self, name)
            setattr(self, "_d" + name, torch.as_tensor(a.astype(np.int64) if a.dtype == np.intp else a.copy(),
                                                      device=self.device))
        self._build_queue()

    def _to_host(self) -> None:
        """The device state -> the numpy arrays (the recipes' refills drawn from the generators)."""
        self._commit_refills()
        for name in self._MIRRORED:
            a = getattr(self, "_d" + name).cpu().numpy()
            getattr(self, name)[...] = a
        self._episode = {k: _host(v) for k, v in self._episode.items()}

    def _build_queue(self) -> None:
        """Each copy's next recipes: its buffer's remaining draws, then ``_refills`` future refills
        drawn from a copy of its generator; no delivery used yet."""
        torch, n = self._torch, self.num_envs
        queue = np.empty((n, self._queue_len), np.int64)
        for i in range(n):
            left = self._rec_buf[i, self._rec_ptr[i]:]
            g = self._gens[i].bit_generator
            ahead = type(g)()
            ahead.state = g.state
            gen = np.random.Generator(ahead)
            parts = [left] + [self._recipe_ids[gen.integers(0, len(self._recipe_ids), _REC_BUF)]
                              for _ in range(self._refills)]
            row = np.concatenate(parts)
            queue[i] = row[:self._queue_len] if len(row) >= self._queue_len else np.pad(row, (0, self._queue_len - len(row)))
        self._d_queue = torch.as_tensor(queue, device=self.device)
        self._d_used = torch.zeros(n, dtype=torch.int64, device=self.device)

    def _commit_refills(self, rebuild: bool = True) -> None:
        """Draw the refills the deliveries since ``_build_queue`` used from the real generators (the
        numpy engine's draws, in its order) and bring the buffers up to date; then (``rebuild``) a
        new queue."""
        used = self._d_used.cpu().numpy()
        if not used.any():
            return
        for i in np.flatnonzero(used):
            total = int(self._rec_ptr[i]) + int(used[i])
            for _ in range(total // _REC_BUF):
                self._refill_recipes(int(i))
            self._rec_ptr[i] = total % _REC_BUF
        if rebuild:
            self._build_queue()
        else:
            self._d_used.zero_()

    def state_dict(self) -> dict[str, Any]:
        self._to_host()
        return super().state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self._to_device()

    def copy_state(self, i: int) -> dict[str, Any]:
        self._to_host()
        return super().copy_state(i)

    def set_copy_state(self, i: int, **fields):
        self._to_host()
        super().set_copy_state(i, **fields)
        self._to_device()
        return self._observe_d()

    def observe(self) -> tuple[Any, dict[str, Any]]:
        return self._observe_d(), self._state_info_d()

    # ---- episodes -----------------------------------------------------------------------------------

    def reset(self, seed: int | None = None) -> tuple[Any, dict[str, Any]]:
        if seed is not None:
            self._seed(seed)
        else:
            self._commit_refills(rebuild=False)
        self._reset_all()
        self._t_ep = 0
        self._needs_reset = False
        return self._observe_d(), self._state_info_d()

    def _reset_all(self) -> None:
        """New episodes for every copy, drawn on the host (after the refills they owe), on the device."""
        torch, T, Q = self._torch, self._T, self._Q
        cells, pos, facing, recipe = self._draw_resets(self._ar)
        counter = np.full((self.num_envs, Q + 1), _NOTHING, np.int64)  # last column: "no counter"
        counter[:, :Q] = _EMPTY
        counter[self._ar[:, None], cells] = self._station_codes
        self._d_counter = torch.as_tensor(counter, device=self.device)
        self._d_counter_feat = T["onehot"][self._d_counter[:, :Q]].reshape(self.num_envs, -1)
        self._d_pos = torch.as_tensor(pos.astype(np.int64), device=self.device)
        self._d_facing = torch.as_tensor(facing.astype(np.int64), device=self.device)
        self._d_code = torch.as_tensor(recipe.astype(np.int64), device=self.device)  # nothing held, empty pot
        self._d_timer = torch.zeros(self.num_envs, dtype=torch.int64, device=self.device)
        self._d_n_dish = torch.zeros_like(self._d_timer)
        self._d_ret = torch.zeros(self.num_envs, dtype=torch.float64, device=self.device)
        self._d_stats = torch.zeros((self.num_envs, 3), dtype=torch.float64, device=self.device)
        self._build_queue()

    # ---- step ---------------------------------------------------------------------------------------

    def _actions(self, actions) -> Any:
        torch = self._torch
        a = torch.as_tensor(actions, device=self.device)
        if a.shape != (self.num_envs,):
            a = a.reshape(self.num_envs)
        if a.dtype.is_floating_point or a.dtype == torch.bool:
            raise TypeError(f"actions must be integers, got {a.dtype}")
        a = a.to(torch.int64)
        if bool(((a < 0) | (a >= NUM_ACTIONS)).any()):
            raise IndexError(f"actions must lie in [0, {NUM_ACTIONS}), got {a.tolist()}")
        return a

    def step(self, actions):
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        torch, T, n, Q = self._torch, self._T, self.num_envs, self._Q
        a = self._actions(actions)
        pos, facing = self._d_pos, self._d_facing
        k = T["face"][(pos * 4 + facing) * NUM_ACTIONS + a]          # counter index interacted with (Q = none)
        self._d_pos = T["move"][pos * NUM_ACTIONS + a]
        self._d_facing = T["turn"][facing * NUM_ACTIONS + a]
        counter = self._d_counter
        idx = counter.gather(1, k[:, None]).squeeze(1) * _NCODE + self._d_code
        code = T["next_code"][idx]
        counter.scatter_(1, k[:, None], T["new_obj"][idx][:, None])
        factor = self._shaping_factor()
        reward = T["shaped"][idx] * np.float32(factor)
        timer = self._d_timer * T["t_mul"][idx] + T["t_add"][idx]
        self._d_timer = timer
        # the numpy engine's rare events, masked over all copies
        ev = torch.where(T["rare"][idx], T["event"][idx], -1)
        useless = (ev == EV_PICK_DISH) & (self._d_n_dish > 0)
        reward = torch.where(useless, reward - np.float32(R_DISH * factor), reward)
        drop, take = ev == EV_DROP_DISH, ev == EV_TAKE_DISH
        self._d_n_dish = self._d_n_dish + drop.to(torch.int64) - take.to(torch.int64)
        col = (NUM_COUNTER_CHANNELS * k + (_DISH_ON_COUNTER - 1)).clamp(max=NUM_COUNTER_CHANNELS * Q - 1)[:, None]
        feat = self._d_counter_feat
        feat.scatter_(1, col, torch.where((drop | take)[:, None], drop[:, None].to(feat.dtype), feat.gather(1, col)))
        right = ev == EV_DELIVER_RIGHT
        deliver = right | (ev == EV_DELIVER_WRONG)
        sparse = torch.where(deliver, T["sparse"][idx], 0.0)
        reward = torch.where(deliver, reward + sparse, reward)
        stats = self._d_stats
        stats[:, 0] += torch.where(deliver, sparse.to(torch.float64), 0.0)
        stats[:, 1] += right.to(torch.float64)
        stats[:, 2] += (deliver & ~right).to(torch.float64)
        used = self._d_used
        new_recipe = self._d_queue.gather(1, used.clamp(max=self._queue_len - 1)[:, None]).squeeze(1)
        code = torch.where(deliver, code + new_recipe - code % 3, code)
        self._d_used = used + deliver.to(torch.int64)
        cooking = T["cooking_after"][idx]
        done_now = cooking & (timer >= self.config.cook_time) if self.config.cook_time > 0 else cooking
        self._d_code = code + done_now.to(torch.int64) * (_NFULL * 3)   # cooking -> done
        self._d_ret += reward.to(torch.float64)
        self._global_step += n
        self._t_ep += 1
        obs = self._observe_d()
        zeros = torch.zeros(n, dtype=torch.bool, device=self.device)
        if self._t_ep >= self.config.episode_length:
            truncated = torch.ones(n, dtype=torch.bool, device=self.device)
            final_obs = obs
            length = torch.full((n,), float(self._t_ep), dtype=torch.float64, device=self.device)
            self._episode = {"return": self._d_ret.clone(), "length": length, "sparse_return": stats[:, 0].clone(),
                             "correct_deliveries": stats[:, 1].clone(), "wrong_deliveries": stats[:, 2].clone()}
            self._commit_refills(rebuild=False)  # _reset_all builds the next episode's queue
            self._reset_all()
            self._t_ep = 0
            obs = self._observe_d()
        else:
            truncated, final_obs = zeros, obs
        if not isinstance(self._episode["return"], torch.Tensor):  # before the first episode ends: zeros
            self._episode = {k: torch.as_tensor(v, device=self.device) for k, v in self._episode.items()}
        info = self._state_info_d()
        info["final_obs"] = final_obs
        info["episode"] = self._episode
        return obs, reward, zeros.clone(), truncated, info

    # ---- observation and info -----------------------------------------------------------------------

    def _observe_d(self) -> Any:
        T = self._T
        obs = self._torch.cat((T["eye"][self._d_pos], self._d_counter_feat, T["tail"][self._d_facing * _NCODE + self._d_code]),
                              dim=1)
        obs[:, self._tcol] = (self._d_timer.to(self._torch.float64) * self._inv_ct).to(obs.dtype)
        return obs

    def _state_info_d(self) -> dict[str, Any]:
        torch, T = self._torch, self._T
        return {
            "action_mask": T["mask"],
            "familiar": T["familiar"][self._d_code],
            "episode_step": torch.full((self.num_envs,), self._t_ep, dtype=torch.int64, device=self.device),
            "agent_cell": T["xy"][self._d_pos],
            "agent_dir": T["dir"][self._d_facing],
        }

