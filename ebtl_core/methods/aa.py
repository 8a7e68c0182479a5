"""Action advising: the teacher may act in every state, with the decaying probability delta(t).

It is EBTL with q = -1 (tau = -inf), whatever q the recipe holds."""
from __future__ import annotations

from ebtl_core.methods.ebtl import EBTL


class ActionAdvising(EBTL):
    name = "aa"

    def quantile(self) -> float:
        return -1.0
