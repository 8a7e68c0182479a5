"""Single-agent, multi-recipe Overcooked (paper section 5.2), batched with numpy.

One agent cooks one soup at a time in a small kitchen. Exactly one recipe (onion, tomato or fish soup)
is active; three matching ingredients go into the pot, the soup cooks for ``cook_time`` steps, the agent
plates it with a dish and delivers it at the serving station. After every delivery (right or wrong) a
new active recipe is drawn uniformly from ``recipes``.

Layouts (``#`` counter, ``.`` floor; (row, col), row 0 at the top)::

    simple (7x7)          ring (8x8)
    #######               ########
    #.....#               #......#
    #.....#               #......#
    #.....#               #..###.#
    #.....#               #..###.#
    #.....#               #......#
    #######               #......#
                          ########

Stations (ingredient dispensers, one pot, a dish dispenser, a serving station) sit on counter cells
that touch the floor; where they are is drawn at every reset (``randomize_positions``).

The package, one module per concern:

* :mod:`.rules` -- ids and integer codes (ingredients, actions, stations, held items, pot states), the
  reference semantics of one interaction and the look-up tables built from it;
* :mod:`.layouts` -- the kitchens (:data:`LAYOUTS`, :func:`get_layout`) and the flat observation's
  slices (:func:`obs_slices`, :func:`obs_size`);
* :mod:`.config` -- :class:`OvercookedConfig`, the validated recipe section (pydantic, unknown keys
  rejected);
* :mod:`.engine` -- :class:`OvercookedBatched`, the :class:`ebtl_core.envs.base.BatchedEnv` over N
  copies, all state in numpy arrays ``[N, ...]`` and the transition a handful of table look-ups (no
  Python loop over copies in ``step``), built by :func:`make_batched`;
* :mod:`.torch_engine` -- :class:`~.torch_engine.OvercookedTorch`, the same engine on torch tensors on a
  device (training on a GPU; ``EnvFamily.make_on_device``), step for step the numpy engine's;
* :mod:`.gym_env` -- :class:`OvercookedGymEnv`, a single-copy gymnasium view (the batched env with N=1);
* :mod:`.render` -- :func:`render_text` and :func:`render_rgb`;
* :mod:`.testing` -- :func:`~.testing.set_copy_state`, ``OvercookedBatched.set_copy_state`` as a function
  (tests, debugging).

Everything public is importable from ``ebtl_core.envs.overcooked`` itself.
docs/overcooked.md has the mechanics, every decision, the exact observation layout and throughput.
"""
from __future__ import annotations

from ebtl_core.envs.overcooked.config import OvercookedConfig
from ebtl_core.envs.overcooked.engine import OvercookedBatched, make_batched
from ebtl_core.envs.overcooked.gym_env import OvercookedGymEnv
from ebtl_core.envs.overcooked.layouts import LAYOUTS, Layout, facing_spots, get_layout, obs_size, obs_slices
from ebtl_core.envs.overcooked.render import render_rgb, render_text
from ebtl_core.envs.overcooked.rules import (  # noqa: F401  (public constants of the old module)
    ACTION_NAMES,
    DIRECTIONS,
    EV_ADD,
    EV_ADD_START,
    EV_DELIVER_RIGHT,
    EV_DELIVER_WRONG,
    EV_DROP_DISH,
    EV_NONE,
    EV_PICK_DISH,
    EV_PICK_ING,
    EV_PLATE,
    EV_PUT_BACK,
    EV_TAKE_DISH,
    HELD_NAMES,
    INGREDIENTS,
    NUM_ACTIONS,
    NUM_COUNTER_CHANNELS,
    R_DELIVER,
    R_DISH,
    R_INGREDIENT,
    R_PLATE,
    R_SPARSE,
    STATION_NAMES,
    Ingredient,
)

__all__ = [
    "ACTION_NAMES",
    "DIRECTIONS",
    "HELD_NAMES",
    "INGREDIENTS",
    "LAYOUTS",
    "NUM_ACTIONS",
    "STATION_NAMES",
    "Layout",
    "OvercookedBatched",
    "OvercookedConfig",
    "OvercookedGymEnv",
    "facing_spots",
    "get_layout",
    "make_batched",
    "obs_size",
    "obs_slices",
    "render_rgb",
    "render_text",
]
