"""The transfer-method registry: a method registers itself by being defined (``Method`` subclasses
with a ``name``), with its config section, its one-line help and its place in tables (``order``).

Methods are discovered, not listed: on first use every module of ``ebtl_core/methods/`` is imported
(a new method is a new file there), then every entry point of the group ``ebtl.methods`` (a method in
another installed package: ``[project.entry-points."ebtl.methods"] mine = "my_pkg.my_method"``), then
every module named in ``EBTL_PLUGINS`` (comma-separated module names, for code that is not installed:
``EBTL_PLUGINS=my_method ebtl transfer ... --method mine``). ``EBTL_PLUGINS`` names env-family
modules too (ebtl_core/envs registers what they define).

This module imports no torch, so read-only code (reports, listings) can ask for a method's order or
help without loading the training stack."""
from __future__ import annotations

import importlib
import os
import pkgutil
from typing import TYPE_CHECKING

from ebtl_core.errors import RunError  # torch-free

if TYPE_CHECKING:  # pragma: no cover
    from ebtl_core.methods.base import Method

#: the paper's methods, in table order (their ``order`` 0-5): what read-only code sorts by without
#: importing any method module
BUILTIN = ("none", "aa", "finetune", "ksrl", "jsrl", "ebtl")
_NOT_METHODS = {"registry"}
ENTRY_POINT_GROUP = "ebtl.methods"

_REGISTRY: dict[str, "type[Method]"] = {}
_DISCOVERED = False


def register(cls: "type[Method]") -> None:
    """Add (or replace) a method class under its ``name``; called by ``Method.__init_subclass__``."""
    _REGISTRY[cls.name] = cls


class PluginError(RunError):
    """A plugin module (EBTL_PLUGINS or an entry point) that cannot be imported (one line)."""


def plugin_modules() -> list[str]:
    """The module names in ``EBTL_PLUGINS`` (comma-separated), in order."""
    return [m.strip() for m in os.environ.get("EBTL_PLUGINS", "").split(",") if m.strip()]


def load_plugins() -> None:
    """Import every ``EBTL_PLUGINS`` module (each registers what it defines); a missing one is one line."""
    for module in plugin_modules():
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise PluginError(f"EBTL_PLUGINS names {module!r}, which cannot be imported ({exc}); put it on "
                              f"PYTHONPATH or fix the name") from None


def _discover() -> None:
    global _DISCOVERED
    if _DISCOVERED:
        return
    _DISCOVERED = True
    import ebtl_core.methods as package
    for info in pkgutil.iter_modules(package.__path__):
        if info.name not in _NOT_METHODS:
            importlib.import_module(f"{package.__name__}.{info.name}")
    from importlib.metadata import entry_points
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            ep.load()
        except Exception as exc:  # noqa: BLE001 - a broken third-party plugin must not stop ebtl
            raise PluginError(f"the {ENTRY_POINT_GROUP} entry point {ep.name!r} ({ep.value}) failed to load: {exc}") from None
    load_plugins()


def methods() -> "dict[str, type[Method]]":
    """Every registered method by name, in table order (``order``, then the name)."""
    _discover()
    return dict(sorted(_REGISTRY.items(), key=lambda kv: (_own_order(kv[1]), kv[0])))


def _own_order(cls) -> int:
    """The ``order`` a method class sets itself (an inherited one does not count: plugins go last)."""
    return int(cls.__dict__.get("order", 100))


def get(name: str) -> "type[Method]":
    found = methods().get(name)
    if found is None:
        raise KeyError(f"unknown method {name!r}; choose one of: {', '.join(methods())}")
    return found


def method_order(name: str) -> int:
    """A method's place in tables and legends, without importing any method module (its ``order``;
    plugins not loaded yet go last)."""
    if name in BUILTIN:
        return BUILTIN.index(name)
    cls = _REGISTRY.get(name)
    return _own_order(cls) if cls is not None else 100
