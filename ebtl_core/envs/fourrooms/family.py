"""The MiniGrid env family's record (``FAMILY``, found by ``ebtl_core.envs``): the batched engine a
config names, its on-device form, the text picture and the tasks' lines. The engines are imported
when one is built, so finding the family (and validating a recipe) imports no minigrid."""
from __future__ import annotations

from .config import TASK_NAMES, FourRoomsConfig, describe, label


def make_batched(config: FourRoomsConfig, seed: int):
    """The batched env for ``config`` (``config.engine``: :class:`FourRoomsNative` or
    :class:`FourRoomsBatched`); its first ``reset()`` seeds copy i with ``seed + i``."""
    if config.engine == "minigrid":
        from .reference import FourRoomsBatched
        return FourRoomsBatched(config, seed=seed)
    from .native import FourRoomsNative
    return FourRoomsNative(config, seed=seed)


def make_on_device(config: FourRoomsConfig, seed: int, device):
    """The native engine on torch tensors on ``device`` (:class:`FourRoomsTorch`: the same data as
    :class:`FourRoomsNative`, bit for bit), or None for the minigrid reference engine."""
    if config.engine == "minigrid":
        return None
    from .torch_engine import FourRoomsTorch
    return FourRoomsTorch(config, seed=seed, device=device)


def register_envs() -> None:
    """Register the four gymnasium ids (idempotent; importing ``ebtl_core.envs`` does it)."""
    from ebtl_core.envs import register_family
    register_family(FAMILY)


_ARROWS = ">v<^"


def render_text(env) -> str:
    """A compact ASCII picture: # wall, G goal, k key, L locked door, D closed door, / open door,
    the agent as an arrow of its facing, and a status line."""
    from minigrid.core.world_object import Door, Goal, Key, Wall

    rows = []
    for y in range(env.height):
        row = []
        for x in range(env.width):
            if (x, y) == tuple(env.agent_pos):
                row.append(_ARROWS[env.agent_dir])
                continue
            cell = env.grid.get(x, y)
            if isinstance(cell, Wall):
                row.append("#")
            elif isinstance(cell, Goal):
                row.append("G")
            elif isinstance(cell, Key):
                row.append("k")
            elif isinstance(cell, Door):
                row.append("L" if cell.is_locked else "/" if cell.is_open else "D")
            else:
                row.append(".")
        rows.append(" ".join(row))
    carrying = type(env.carrying).__name__.lower() if env.carrying is not None else "nothing"
    rows.append(f"task: {env.config.task}/{env.config.variant}   goal room: {getattr(env, 'goal_room', None)}   "
                f"carrying: {carrying}   familiar: {env.is_familiar()}   step: {env.step_count}/{env.max_steps}")
    return "\n".join(rows)


LEGEND = "# wall  . floor  G goal  k key  L locked door  D closed door  / open door  > v < ^ the agent, facing right/down/left/up"


def grid_shape(config: FourRoomsConfig) -> tuple[int, int]:
    """(height, width) of the grid: both 2 * room_size + 3."""
    side = 2 * config.room_size + 3   # geometry.grid_side, without importing minigrid
    return side, side


def _family():
    from ebtl_core.envs import EnvFamily
    return EnvFamily(
        name="minigrid", config=FourRoomsConfig, make_batched=make_batched, episode_limit_field="max_steps",
        label=label, tasks={name: {"task": t, "variant": v} for (t, v), name in TASK_NAMES.items()},
        gym_entry_point="ebtl_core.envs.fourrooms.reference:FourRoomsEnv", render_text=render_text, default_arch="grid_conv",
        make_on_device=make_on_device, legend=LEGEND, describe=describe,
        report_items=("transfer_grid", "guidance", "curves", "energy", "regularisation", "heatmap"),
        eval_labels={"mean_return": "evaluation return (success reward)"}, paper_figures={"curves": "Fig. 3b/4b"},
        eval_bounds={"mean_return": (0.0, 1.0)},   # one goal reward, at most 1 (either reward form)
        grid_shape=grid_shape,
    )


FAMILY = _family()
