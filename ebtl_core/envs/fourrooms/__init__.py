"""The paper's two MiniGrid four-room transfer tasks: Alternating Goal and Locked Room.

One module per concern, each importing only those before it (no cycle)::

    config ─┐                    the recipe section (pydantic only), task names, labels
    geometry ┼─► reference ─► native ─► torch_engine
    draws ───┘        family (the env-family record; builds an engine when asked)

* :mod:`.config` -- :class:`FourRoomsConfig`, the validated recipe section (pydantic, unknown keys
  rejected), the canonical task names (:data:`TASK_NAMES`, :func:`label`) and :func:`describe`;
* :mod:`.geometry` -- actions, action masks, rooms, cells and doorways (pure functions of room_size);
* :mod:`.draws` -- a numpy Generator from its saved state, and fast exact ``integers(k)`` draws;
* :mod:`.reference` -- :class:`FourRoomsEnv` (one gymnasium/minigrid env, the reference of a single
  copy, registered by ``ebtl_core.envs`` under the canonical task names, e.g.
  ``EBTL/minigrid-alt_goal-target-v0``) and :class:`FourRoomsBatched` (N copies in a loop, same-step
  autoreset);
* :mod:`.native` -- :class:`FourRoomsNative`, array operations over all copies, the same data for the
  same seed; :mod:`.torch_engine` -- :class:`FourRoomsTorch`, the same engine on torch tensors;
* :mod:`.family` -- ``FAMILY`` (what ``ebtl_core.envs`` finds): :func:`make_batched` builds the engine
  ``config.engine`` names, :func:`make_on_device`, :func:`render_text`.

Everything public is importable from ``ebtl_core.envs.fourrooms`` itself; only the config is imported
with the package (the rest on first use), so recipe validation needs no minigrid.
See docs/envs_minigrid.md for the task definitions, the mask rules, the familiarity labels and the
measured throughput.
"""
from __future__ import annotations

import importlib

from .config import DEFAULT_START_ROOMS, ENV_IDS, TASK_NAMES, FourRoomsConfig, describe, label

#: public name -> the module of this package that defines it (imported on first use)
_LAZY = {
    **dict.fromkeys(("ACTION_NAMES", "NUM_ACTIONS", "DOOR_COLOR", "doorways", "grid_side", "room_bounds", "room_cells",
                     "room_of"), "geometry"),
    "FourRoomsEnv": "reference", "FourRoomsBatched": "reference",
    "FourRoomsNative": "native", "FourRoomsTorch": "torch_engine",
    **dict.fromkeys(("FAMILY", "LEGEND", "make_batched", "make_on_device", "register_envs", "render_text"), "family"),
}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["DEFAULT_START_ROOMS", "ENV_IDS", "TASK_NAMES", "FourRoomsConfig", "describe", "label", *_LAZY]
