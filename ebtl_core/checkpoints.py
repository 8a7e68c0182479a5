"""Checkpoint files: written atomically, verified by sha256 before every load, and loaded with
``torch.load(weights_only=True)``: they hold tensors, numbers, strings and containers of those only
(env state as arrays, never a pickled object), so nothing read from a database row or an artifact
directory can execute code."""
from __future__ import annotations

import io
import os
import pickle
from pathlib import Path
from typing import Any, Mapping

import torch

from ebtl_core.errors import CheckpointError
from ebtl_core.safe_state import from_safe, to_safe
from ebtl_core.store import StoreError, sha256_file

FORMAT = "ebtl-checkpoint-2"


def save(path: Path, state: dict[str, Any]) -> str:
    """Write ``state`` (numpy arrays allowed anywhere: they are stored as tensors) to ``path``
    through a temporary file and a rename; returns the file's sha256."""
    path = Path(path)
    buf = io.BytesIO()
    torch.save({"format": FORMAT, **to_safe(state)}, buf)
    tmp = path.with_suffix(".tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_bytes(buf.getvalue())
        os.replace(tmp, path)
        return sha256_file(path)
    except OSError as exc:   # a full disk, a read-only or missing artifacts directory: one line, no partial file
        tmp.unlink(missing_ok=True)
        raise CheckpointError(f"cannot write checkpoint {path}: {exc.strerror or exc} (checkpoints go under "
                              f"EBTL_ARTIFACTS, else ebtl-artifacts/ beside the database)") from None


def load(store, row: Mapping[str, Any], device: torch.device | str = "cpu", what: str = "checkpoint") -> dict[str, Any]:
    """The checkpoint of a ``checkpoints`` row: verified against its recorded sha256 by the store that
    owns it, then loaded tensors-only; numpy arrays come back as they were saved. Raises
    CheckpointError with one line otherwise."""
    try:
        path = store.verify_checkpoint(row)
    except StoreError as exc:
        raise CheckpointError(str(exc)) from None
    try:
        state = torch.load(path, map_location=device, weights_only=True)
    except pickle.UnpicklingError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{what} {path} holds more than tensors, numbers and strings (written by an older ebtl, "
                              f"or crafted), so it is not loaded: {first[:160]}") from None
    except (RuntimeError, EOFError, OSError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{what} {path} cannot be read ({first[:160]})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"{what} {path} is not an {FORMAT} file")
    return from_safe(state)
