"""Reading a run's stored resolved recipe as plain data (no validation, no torch)."""
from __future__ import annotations

from typing import Any

import yaml

from ebtl_core.recipe import marked_keys


def flat_config(recipe_text: str) -> dict[str, Any]:
    """The resolved recipe as dotted keys: ``{"energy.m_in": 10.0, "transfer.ebtl.q": 0.2, ...}``.
    A key added after the run was made (``recipe.ADDED_LATER``) reads as the default it held."""
    out: dict[str, Any] = {}

    def walk(node, prefix):
        if isinstance(node, dict):
            for k, v in node.items():
                walk(v, f"{prefix}{k}.")
        else:
            out[prefix[:-1]] = node
    walk(yaml.safe_load(recipe_text) or {}, "")
    return {**marked_keys(out.get("env.family"))[0], **out}
