"""Test and debugging helpers for Overcooked: put a copy into a chosen state.

:func:`set_copy_state` is ``OvercookedBatched.set_copy_state`` as a function; the engine's own step
never calls it.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ebtl_core.envs.overcooked.engine import OvercookedBatched

__all__ = ["set_copy_state"]


def set_copy_state(env: OvercookedBatched, i: int, **fields):
    """Overwrite parts of copy ``i``'s state; returns the new observation batch. The fields and their
    meaning: :meth:`OvercookedBatched.set_copy_state`."""
    return env.set_copy_state(i, **fields)
