"""The recipes and studies that ship with the package, and the one place a recipe or study argument
is resolved: a file as given if there is one, else a shipped recipe or study by name.

They live in ``ebtl_core/data/recipes`` and ``ebtl_core/data/studies``, found through
``importlib.resources``: real files in a wheel; in a checkout (an editable install) those two are
symlinks to the repository's ``recipes/`` and ``studies/``, so both keep the layout that studies'
``../recipes/...`` paths rely on. A name is a path below that folder, with or without ``.yaml``
and with or without the folder's own name in front: ``minigrid/demo``,
``recipes/minigrid/demo.yaml`` (the README's path, so it works from any directory too),
``alt_goal_main``. Files named ``_*.yaml`` are fragments other recipes extend: found by name, not
listed. Torch-free (``ebtl recipes list`` imports nothing heavy).
"""
from __future__ import annotations

import fnmatch
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path, PurePosixPath

from ebtl_core.errors import RecipeError

#: what a shipped kind is called -> its folder below ebtl_core/data
FOLDERS = {"recipe": "recipes", "study": "studies"}


@dataclass(frozen=True)
class Shipped:
    kind: str          # recipe | study
    name: str          # e.g. minigrid/demo
    path: Path
    description: str   # the first sentence of its leading comment ('' if none)


def folder(kind: str) -> Path:
    """The folder of the shipped recipes or studies (absolute)."""
    root = resources.files("ebtl_core") / "data" / FOLDERS[kind]
    if not isinstance(root, Path):  # a zip import: the YAML files must be files (extends: is by path)
        raise RecipeError(f"the shipped {FOLDERS[kind]} are not on disk ({root}); install ebtl as files (pip install)")
    if not root.is_dir():  # e.g. a checkout made without symlinks (git config core.symlinks false)
        raise RecipeError(f"the shipped {FOLDERS[kind]} are missing: {root} is not a folder")
    return root.resolve()


def find(name: str | Path, kind: str) -> Path | None:
    """The shipped recipe or study ``name`` names, or None."""
    text = str(name).replace("\\", "/")
    parts = PurePosixPath(text).parts
    if parts and parts[0] == FOLDERS[kind]:
        parts = parts[1:]
    if not parts or text.startswith("/") or any(p in (".", "..") for p in parts):
        return None
    if not parts[-1].endswith(".yaml"):
        parts = (*parts[:-1], parts[-1] + ".yaml")
    path = folder(kind).joinpath(*parts)
    return path if path.is_file() else None


def resolve(arg: str | Path, kind: str) -> Path:
    """A recipe or study argument: the file it names if there is one (as given), else the shipped one
    of that name; a relative name that is neither is a ``RecipeError`` in one line. An absolute path
    is returned as it is (never a shipped name: the loader says the file is not found)."""
    path = Path(arg)
    if path.is_file() or path.is_absolute():
        return path
    found = find(arg, kind)
    if found is None:
        raise RecipeError(f"no {kind} {str(arg)!r}: not a file, and not a shipped {kind} (ebtl recipes list)")
    return found


def locate(name: str) -> Path:
    """The shipped recipe or study called ``name`` (``recipes/`` or ``studies/`` in front picks the
    kind), for ``ebtl recipes path``."""
    found = [path for kind in FOLDERS if (path := find(name, kind)) is not None]
    if not found:
        raise RecipeError(f"no shipped recipe or study {name!r} (ebtl recipes list)")
    if len(found) > 1:
        raise RecipeError(f"{name!r} is a shipped recipe and a shipped study; say recipes/{name} or studies/{name}")
    return found[0]


def shipped(kind: str | None = None) -> list[Shipped]:
    """Every shipped recipe and study (or those of one kind), fragments (``_*.yaml``) left out,
    sorted by kind (recipes first) and name."""
    out = []
    for k in ([kind] if kind else list(FOLDERS)):
        root = folder(k)
        for path in sorted(root.rglob("*.yaml")):
            rel = path.relative_to(root)
            if rel.name.startswith("_"):
                continue
            out.append(Shipped(k, rel.with_suffix("").as_posix(), path, description(path)))
    return out


def description(path: Path, width: int = 100) -> str:
    """The first sentence of a file's leading comment, at most ``width`` characters."""
    lines = []
    with path.open(encoding="utf-8") as fh:
        for line in fh:
            line = line.strip()
            if not line.startswith("#"):
                break
            text = line[1:]
            if not text.strip() or text.startswith("  "):
                break  # a blank comment line or an indented example (a command) ends it
            lines.append(text.strip())
    text = " ".join(lines)
    match = re.search(r"(?<=\.)\s+(?![a-z0-9])", text)  # where the first sentence ends (not "Fig. 8")
    text = text[:match.start()] if match else text
    if len(text) > width:
        text = text[:width - 3].rsplit(" ", 1)[0] + "..."
    return text


def transfers_for(env: str, teacher_recipe: str | None = None) -> list[str]:
    """The shipped transfer recipes (names) whose ``transfer.teacher_envs`` take a teacher trained on
    ``env``; the one beside ``teacher_recipe`` (its folder's ``transfer.yaml``) first."""
    from ebtl_core.recipe import load_raw
    found = []
    for s in shipped("recipe"):
        try:
            data = load_raw(s.path)
        except RecipeError:
            continue
        transfer = data.get("transfer") if isinstance(data.get("transfer"), dict) else {}
        patterns = transfer.get("teacher_envs") or []
        if data.get("kind") == "transfer" and any(fnmatch.fnmatchcase(env, str(p)) for p in patterns):
            found.append(s)
    beside = Path(teacher_recipe).resolve().parent if teacher_recipe and Path(teacher_recipe).exists() else None
    found.sort(key=lambda s: (s.path.parent != beside, s.name))
    return [s.name for s in found]
