"""A module imported on first use: ``torch = lazy_module("torch", globals())`` binds a stand-in that, on
its first attribute access, imports the module and puts it in that namespace in its own place (later
accesses are plain global look-ups). Code that only defines classes and configs (the transfer methods,
the store) then imports no torch or numpy until something computes: recipe validation, listings and
``ebtl study status`` stay light."""
from __future__ import annotations

import importlib
from typing import Any


class _LazyModule:
    def __init__(self, name: str, namespace: dict, alias: str):
        self._name, self._namespace, self._alias = name, namespace, alias

    def __getattr__(self, attr: str) -> Any:
        module = importlib.import_module(self._name)
        if self._namespace.get(self._alias) is self:
            self._namespace[self._alias] = module
        return getattr(module, attr)

    def __repr__(self) -> str:
        return f"<{self._name}, imported on first use>"


def lazy_module(name: str, namespace: dict, alias: str | None = None) -> Any:
    """A stand-in for module ``name`` that imports it on first attribute access and then replaces itself
    with it in ``namespace`` under ``alias`` (default: the last part of ``name``)."""
    return _LazyModule(name, namespace, alias or name.rsplit(".", 1)[-1])
