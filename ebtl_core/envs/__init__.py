"""Environment families. ``make_env`` turns a validated env config into a batched env."""
from __future__ import annotations

from ebtl_core.envs.base import BatchedEnv


def make_env(config, seed: int, num_envs: int | None = None) -> BatchedEnv:
    """Build the batched env a config describes (``num_envs`` overrides the config's copies)."""
    if num_envs is not None:
        config = config.model_copy(update={"num_envs": num_envs})
    if config.family == "minigrid":
        from ebtl_core.envs import fourrooms
        return fourrooms.make_batched(config, seed)
    if config.family == "overcooked":
        from ebtl_core.envs import overcooked
        return overcooked.make_batched(config, seed)
    raise ValueError(f"unknown env family {config.family!r}")


def episode_limit(config) -> int:
    return config.max_steps if config.family == "minigrid" else config.episode_length


__all__ = ["BatchedEnv", "make_env", "episode_limit"]
