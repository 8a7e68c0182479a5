"""The native four-room engine on torch tensors on a device (:class:`FourRoomsTorch`): the same
transitions, observations, infos and episodes as :class:`~ebtl_core.envs.fourrooms.native.FourRoomsNative`,
bit for bit. torch is imported when one is built."""
from __future__ import annotations

from typing import Any

import numpy as np

from .config import FourRoomsConfig
from .geometry import NUM_ACTIONS
from .native import (AGENT_ENC, DOOR_OPEN, EMPTY, GOAL, KEY, KIND_ENC, KIND_MASK, MOVE, TOGGLED, TURN, VIEW, VIEW_AGENT,
                     FourRoomsNative)
from .reference import FourRoomsEnv

__all__ = ["FourRoomsTorch"]


class FourRoomsTorch(FourRoomsNative):
    """:class:`FourRoomsNative` with its state and its step on torch tensors on ``device``
    (``FourRoomsTorch(config, seed, device="cuda")``): the same transitions, observations, infos and
    episodes, bit for bit (tested on CPU tensors against the numpy engine), returned as tensors on the
    device (obs uint8, reward float32, terminated/truncated/masks bool, cells and steps int64, the
    episode statistics float32). Actions may be a tensor (any device) or an array.

    Episode generation stays on the host: the copies that finish a step get their draws from their
    own numpy generators, as in the numpy engine, and the new episodes are written to the device, so
    a step waits for the device once (to learn which copies finished). ``state_dict()`` /
    ``load_state_dict()`` go through the numpy engine's arrays: the same format, interchangeable
    with both other engines. Training uses it on a non-CPU device (``Runner(device="cuda")``:
    ``envs.make_env(..., device=...)``), and on CPU tensors where a Runner is asked to
    (``env_on_device=True``, what the tests use)."""

    def __init__(self, config: FourRoomsConfig, seed: int | None = None, device: Any = "cpu"):
        import torch

        super().__init__(config, seed)  # geometry, tables, generators; its arrays mirror the state for checkpoints
        self._torch = torch
        self.device = torch.device(device)

        def t(a: np.ndarray) -> Any:
            return torch.as_tensor(np.ascontiguousarray(a), device=self.device)

        n, s = self.num_envs, self._stride
        self._T = {  # tables (kinds index them as int64: a uint8 index would be a boolean mask in torch)
            "delta": t(self._delta), "move": t(MOVE), "turn": t(TURN), "mask": t(KIND_MASK),
            "enc": t(KIND_ENC), "toggled": t(TOGGLED.astype(np.int64)), "agent": t(AGENT_ENC),
            "xy": t(np.ascontiguousarray(self._xy_v16).view(np.int64).reshape(s, 2)),
            "row_kind": t(self._row_kind.astype(np.int64)), "row_enc": t(self._row_enc),
            "base": t(self._base), "rows_wh": t(self._rows_wh),
        }
        if not self._full:
            self._T["view"] = t(self._view)
        self._to_device()

    # ---- host <-> device ----------------------------------------------------------------------------

    _MIRRORED = ("_kind", "_enc", "_cell", "_dir", "_steps", "_carrying", "_goal", "_goal_room", "_key_pos",
                 "_returns")

    def _to_device(self) -> None:
        """The numpy arrays -> the device state."""
        torch = self._torch
        for name in self._MIRRORED:
            a = getattr(self, name)
            setattr(self, "_t" + name, torch.as_tensor(a.astype(np.int64) if name == "_kind" else a.copy(),
                                                      device=self.device))
        self._t_enc2 = self._t_enc.view(self.num_envs * self._stride, 3)

    def _to_host(self) -> None:
        """The device state -> the numpy arrays (what state_dict and envs read)."""
        for name in self._MIRRORED:
            a = getattr(self, "_t" + name).cpu().numpy()
            getattr(self, name)[...] = a.astype(np.uint8) if name == "_kind" else a

    def state_dict(self) -> dict[str, Any]:
        self._to_host()
        return super().state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self._to_device()

    @property
    def envs(self) -> list[FourRoomsEnv]:
        self._to_host()
        return super().envs

    # ---- episodes -----------------------------------------------------------------------------------

    def reset(self, seed: int | None = None) -> tuple[Any, dict[str, Any]]:
        out = super().reset(seed)  # seeds and draws on the host, writes through _write_episodes
        self._t_returns.zero_()
        return out

    def _write_episodes(self, rows, goals, goal_rooms, cells, dirs, keys) -> None:
        torch, dev, T = self._torch, self.device, self._T
        r = torch.as_tensor(list(rows), dtype=torch.int64, device=dev)
        goal, goal_room, cell, direction = torch.tensor([goals, goal_rooms, cells, dirs], dtype=torch.int64,
                                                        device=dev)
        kind2 = self._t_kind.view(self.num_envs, self._stride)
        kind2[r] = T["row_kind"]
        self._t_enc[r] = T["row_enc"]
        kind2[r, goal] = GOAL
        self._t_enc[r, goal] = T["enc"][GOAL]
        if self._locked:
            key = torch.tensor(keys, dtype=torch.int64, device=dev)
            kind2[r, key] = KEY
            self._t_enc[r, key] = T["enc"][KEY]
            self._t_key_pos[r] = key
        self._t_goal[r], self._t_goal_room[r] = goal, goal_room
        self._t_cell[r], self._t_dir[r] = cell, direction
        self._t_steps[r] = 0
        self._t_carrying[r] = False

    # ---- step ---------------------------------------------------------------------------------------

    def _actions(self, actions) -> Any:
        torch = self._torch
        try:
            a = torch.as_tensor(actions, device=self.device).reshape(self.num_envs)
        except (TypeError, ValueError, RuntimeError) as e:  # torch says RuntimeError for a wrong size
            raise ValueError(f"actions must be integers 0..6, one per copy: {e}") from None
        if a.dtype != torch.int64:
            a = a.to(torch.int64)
        bad = (a < 0) | (a >= NUM_ACTIONS)
        if bool(bad.any()):
            raise ValueError(f"actions must be in 0..{NUM_ACTIONS - 1} (minigrid's actions), got {a[bad][:5].tolist()}")
        return a

    def step(self, actions) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        if not self._ready:
            raise RuntimeError("FourRoomsTorch.step() before reset(): call reset() first")
        torch, T, n = self._torch, self._T, self.num_envs
        a = self._actions(actions)
        steps = self._t_steps
        steps += 1
        cell, d = self._t_cell, self._t_dir
        front = cell + T["delta"][d]
        gfront = T["base"] + front
        fk = self._t_kind[gfront]
        move = T["move"][a * 8 + fk]
        self._t_cell = torch.where(move != 0, front, cell)
        terminated = move == 2
        self._t_dir = (d + T["turn"][a]) & 3
        if self._locked:
            self._act_on_objects(a, fk, gfront)
        truncated = steps >= self._max_steps
        done = terminated | truncated
        final_obs = torch.zeros((n, *self.obs_shape), dtype=torch.uint8, device=self.device)
        episode = torch.zeros((3, n), dtype=torch.float32, device=self.device)
        if self._minigrid_reward:  # MiniGridEnv._reward in float64, as the numpy engine computes it
            reward64 = torch.where(terminated, 1 - 0.9 * (steps.to(torch.float64) / self._max_steps), 0.0)
        else:
            reward64 = terminated.to(torch.float64)
        reward = reward64.to(torch.float32)
        rows = torch.nonzero(done).flatten()
        if rows.numel():  # the one wait for the device: which copies start an episode
            final_obs[rows] = self._observe(rows)
            returns = self._t_returns
            returns[rows] += reward64[rows]
            episode[0, rows] = returns[rows].to(torch.float32)
            episode[1, rows] = steps[rows].to(torch.float32)
            episode[2, rows] = terminated[rows].to(torch.float32)
            returns[rows] = 0.0
            self._start_episodes(rows.tolist())
        info = self._state_info()
        info["final_obs"] = final_obs
        info["success"] = terminated
        info["episode"] = {"return": episode[0], "length": episode[1], "success": episode[2]}
        return self._observe(), reward, terminated.clone(), truncated, info

    def _act_on_objects(self, a, fk, gfront) -> None:
        rows = self._torch.nonzero(a >= 3).flatten()
        if not rows.numel():
            return
        a, fk, carrying = a[rows], fk[rows], self._t_carrying[rows]
        pickup = rows[(a == 3) & (fk == KEY) & ~carrying]
        drop = rows[(a == 4) & (fk == EMPTY) & carrying]
        toggle = (a == 5) & (fk >= DOOR_OPEN)
        if pickup.numel():
            self._set_cells(gfront[pickup], EMPTY)
            self._t_carrying[pickup] = True
        if drop.numel():
            self._set_cells(gfront[drop], KEY)
            self._t_carrying[drop] = False
        if bool(toggle.any()):
            self._set_cells(gfront[rows[toggle]], self._T["toggled"][fk[toggle], carrying[toggle].to(self._torch.int64)])

    def _set_cells(self, g, kinds) -> None:
        self._t_kind[g] = kinds
        self._t_enc2[g] = self._T["enc"][kinds]

    # ---- observation and info -----------------------------------------------------------------------

    def _observe(self, rows=None) -> Any:
        T = self._T
        cell, d = (self._t_cell, self._t_dir) if rows is None else (self._t_cell[rows], self._t_dir[rows])
        k = len(cell)
        if self._full:
            obs = self._t_enc.clone() if rows is None else self._t_enc[rows]
            obs.view(-1, 3)[T["rows_wh"][:k] + cell] = T["agent"][d]
            return obs.view(k, self._side, self._side, 3)
        base = T["base"] if rows is None else T["base"][rows]
        t = (cell * 4 + d) * 2
        if self._locked:
            t = t + (self._t_kind[base + self._door] == DOOR_OPEN).to(self._torch.int64)
        idx = T["view"][t]
        if self._locked:
            carrying = self._t_carrying if rows is None else self._t_carrying[rows]
            idx[:, VIEW_AGENT] += carrying.to(self._torch.int64)
        idx = idx + base[:, None]
        return self._t_enc2[idx.view(-1)].view(k, VIEW, VIEW, 3)

    def _state_info(self) -> dict[str, Any]:
        torch, T = self._torch, self._T
        cell, d = self._t_cell, self._t_dir
        if self._task == "alt_goal":
            familiar = self._t_goal_room == 1
        elif self._locked:
            familiar = self._t_carrying.clone()
        else:
            familiar = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        return {
            "action_mask": T["mask"][self._t_kind[T["base"] + cell + T["delta"][d]]],
            "familiar": familiar,
            "episode_step": self._t_steps.clone(),
            "agent_cell": T["xy"][cell],
            "agent_dir": d.clone(),
        }
