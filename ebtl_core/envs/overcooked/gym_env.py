"""A single-copy gymnasium view of Overcooked (the batched env with N=1)."""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ebtl_core.envs.overcooked.config import OvercookedConfig
from ebtl_core.envs.overcooked.engine import OvercookedBatched
from ebtl_core.envs.overcooked.rules import ACTION_NAMES, NUM_ACTIONS


class OvercookedGymEnv(gym.Env):
    """One copy as a gymnasium env (built on :class:`OvercookedBatched` with N=1).

    ``copy_index`` selects which copy of a batched env with the same seed this view reproduces. At the
    end of an episode ``step`` returns the episode's last observation with ``truncated=True``; the
    following ``reset()`` (without a seed) returns the next episode, which the batched env already
    drew in that step, so the view and the batched copy stay identical across episodes.
    """

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 8}
    #: after an episode's last step the batched env below has already drawn the next episode, so
    #: ``render()`` then shows that one, not the end state (``ebtl render`` stops a step earlier)
    renders_final_state = False
    #: what each action index does (captions of `ebtl render`)
    action_names = ACTION_NAMES

    def __init__(
        self,
        config: OvercookedConfig,
        seed: int | None = None,
        copy_index: int = 0,
        render_mode: str | None = None,
    ):
        super().__init__()
        self.config = config.model_copy(update={"num_envs": 1})
        self.batched = OvercookedBatched(self.config, seed=seed, copy_offset=copy_index)
        self.observation_space = spaces.Box(0.0, 1.0, self.batched.obs_shape, np.float32)
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self.render_mode = render_mode
        self._pending: tuple[np.ndarray, dict[str, Any]] | None = None

    @staticmethod
    def _info0(info: dict[str, Any]) -> dict[str, Any]:
        out = {
            "action_mask": info["action_mask"][0].copy(),
            "familiar": bool(info["familiar"][0]),
            "episode_step": int(info["episode_step"][0]),
        }
        return out

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is None and self._pending is not None:
            obs, info = self._pending
        else:
            obs, info = self.batched.reset(seed=seed)
        self._pending = None
        return obs[0].copy(), self._info0(info)

    def step(self, action):
        obs, rew, term, trunc, info = self.batched.step(np.array([int(action)], np.intp))
        out = self._info0(info)
        if trunc[0] or term[0]:
            self._pending = (obs, info)
            obs = info["final_obs"]
            out["episode"] = {k: float(v[0]) for k, v in info["episode"].items()}
            out["episode_step"] = self.config.episode_length
        return obs[0].copy(), float(rew[0]), bool(term[0]), bool(trunc[0]), out

    def set_global_step(self, step: int) -> None:
        self.batched.set_global_step(step)

    def render(self):
        from ebtl_core.envs.overcooked.render import render_rgb, render_text  # render imports this module

        if self.render_mode == "rgb_array":
            return render_rgb(self)
        return render_text(self)
