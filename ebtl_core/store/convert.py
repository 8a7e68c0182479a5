"""Values between numpy and SQL: columns of arrays (numpy, lists, CPU or device tensors) checked against a
table and turned into lists of Python scalars for an INSERT (cheaply: one ``tolist`` a column), JSON
text for free-form values, and query rows back into typed pandas frames. numpy and pandas are imported
on first use, so ``import ebtl_core.store`` and ``ebtl list runs`` stay light."""

from __future__ import annotations

import datetime as _dt
import json
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import sqlalchemy as sa

from ebtl_core.lazy import lazy_module

from . import models as m
from .errors import StoreError

if TYPE_CHECKING:
    import numpy as np
    import pandas as pd
else:  # numpy on first use: ``import ebtl_core.store`` and ``ebtl list runs`` skip its ~0.13 s import
    np = lazy_module("numpy", globals(), "np")


# numpy -> Python values, a column at a time


def is_bool(col: sa.Column) -> bool:
    return isinstance(col.type, sa.Boolean)


def is_int(col: sa.Column) -> bool:
    return isinstance(col.type, sa.Integer)


def is_float(col: sa.Column) -> bool:
    return isinstance(col.type, sa.Float)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (_dt.datetime, _dt.date)):
        return obj.isoformat()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def to_json(value: Any) -> str | None:
    if value is None:
        return None
    if isinstance(value, str):
        return value
    return json.dumps(value, default=_json_default, allow_nan=False, sort_keys=True)


def from_json(text: str | None) -> Any:
    if text is None:
        return None
    try:
        return json.loads(text)
    except (TypeError, ValueError):
        return text


def _nan_to_none(values: list, arr: np.ndarray) -> list:
    nan = np.isnan(arr)
    if nan.any():
        for i in np.flatnonzero(nan).tolist():
            values[i] = None
    return values


def host_array(value: Any) -> Any:
    """torch tensors (any device) -> numpy; everything else unchanged."""
    if hasattr(value, "detach") and hasattr(value, "cpu"):
        return value.detach().cpu().numpy()
    return value


def _convert(what: str, col: sa.Column, value: Any, n: int) -> list:
    """A column of ``n`` values as a list of Python scalars (None for NULL)."""
    if not (is_bool(col) or is_int(col) or is_float(col)):  # text: JSON-encode non-strings
        seq = list(value) if isinstance(value, (list, tuple)) else np.asarray(value, dtype=object).tolist()
        if len(seq) != n:
            raise StoreError(f"{what}: column '{col.name}' has {len(seq)} values, the others {n}")
        values = [to_json(v) for v in seq]
        if not col.nullable and any(v is None for v in values):
            raise StoreError(f"{what}: column '{col.name}' has missing values but may not be NULL")
        return values
    arr = np.asarray(value)
    if arr.ndim == 0:
        arr = np.broadcast_to(arr, (n,))
    if arr.ndim != 1 or arr.shape[0] != n:
        raise StoreError(
            f"{what}: column '{col.name}' must be 1-D with {n} values like the others, got shape "
            f"{tuple(np.shape(value))}"
        )
    kind = arr.dtype.kind
    if is_bool(col):
        if kind == "b":
            return arr.tolist()
        if kind in "iu":
            return (arr != 0).tolist()
        if kind == "f":
            values = (arr != 0).tolist()
            if not col.nullable and np.isnan(arr).any():
                raise StoreError(f"{what}: column '{col.name}' has NaN but may not be NULL")
            return _nan_to_none(values, arr)
        if kind == "O":
            values = [None if v is None else bool(v) for v in arr.tolist()]
        else:
            raise StoreError(f"{what}: column '{col.name}' must be boolean, got dtype {arr.dtype}")
    elif is_int(col):
        if kind in "iub":
            return arr.astype(np.int64, copy=False).tolist()
        if kind == "f":
            if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
                raise StoreError(f"{what}: column '{col.name}' must hold integers, got {arr.dtype} values")
            return arr.astype(np.int64).tolist()
        if kind == "O":
            values = [None if v is None else int(v) for v in arr.tolist()]
        else:
            raise StoreError(f"{what}: column '{col.name}' must be integer, got dtype {arr.dtype}")
    elif is_float(col):
        if kind in "fiub":
            farr = arr.astype(np.float64, copy=False)
            values = farr.tolist()
            if kind == "f":
                if not col.nullable and np.isnan(farr).any():
                    raise StoreError(f"{what}: column '{col.name}' has NaN but may not be NULL")
                values = _nan_to_none(values, farr)
            return values
        if kind == "O":
            values = [
                None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)
                for v in arr.tolist()
            ]
        else:
            raise StoreError(f"{what}: column '{col.name}' must be numeric, got dtype {arr.dtype}")
    else:
        raise AssertionError(col)
    if not col.nullable and any(v is None for v in values):
        raise StoreError(f"{what}: column '{col.name}' has missing values but may not be NULL")
    return values


def column_lists(
    what: str, table: sa.Table, columns: Mapping[str, Any], required: Sequence[str]
) -> tuple[list[str], list[list], int]:
    """Validate a dict of columns against ``table``; return (names, value lists, row count)."""
    known = {c.name for c in table.columns if c.name not in ("run_id", "id")}
    columns = {k: host_array(v) for k, v in columns.items()}
    unknown = sorted(set(columns) - known)
    if unknown:
        raise StoreError(f"{what}: unknown column(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    missing = [name for name in required if columns.get(name) is None]
    if missing:
        raise StoreError(f"{what}: missing required column(s) {', '.join(missing)}")
    n = None
    for name, value in columns.items():
        if value is None:
            continue
        if name == "extra" and isinstance(value, (list, tuple)):
            length = len(value)
        elif np.ndim(value) == 0:
            continue
        else:
            length = int(np.shape(value)[0])
        if n is None:
            n = length
        elif length != n:
            raise StoreError(f"{what}: columns have different lengths ({n} and {length} for '{name}')")
    if n is None:
        raise StoreError(f"{what}: at least one column must be an array (all values were scalars)")
    names, lists = [], []
    for col in table.columns:
        if col.name in columns and columns[col.name] is not None:
            names.append(col.name)
            lists.append(_convert(what, col, columns[col.name], n))
    return names, lists, n


# --------------------------------------------------------------------------------------------------
# Query results -> pandas


def series(col: sa.Column, values: Sequence[Any]):
    import pandas as pd
    if is_bool(col):  # values may be bools or (raw SQLite) 0/1 integers
        if not col.nullable:
            return np.array(values, dtype=bool)
        obj = np.array(values, dtype=object)
        mask = np.equal(obj, None)
        return pd.arrays.BooleanArray(np.where(mask, False, obj).astype(bool), mask)
    if is_int(col):
        if col.nullable:
            return pd.array(list(values), dtype="Int64")
        return np.array(values, dtype=np.int64)
    if is_float(col):
        return np.array(values, dtype=np.float64)
    if isinstance(col.type, m.UTCDateTime):
        return pd.to_datetime(pd.Series(list(values), dtype=object), utc=True)
    if col.name == "extra":
        return pd.Series([from_json(v) for v in values], dtype=object)
    return pd.Series(list(values), dtype=object)


def frame(rows: Sequence[Sequence[Any]], cols: Sequence[sa.Column]) -> pd.DataFrame:
    import pandas as pd
    data = list(zip(*rows)) if rows else [() for _ in cols]
    out = pd.DataFrame({c.name: series(c, v) for c, v in zip(cols, data)})
    out.index = pd.RangeIndex(len(rows))
    return out


def is_missing(value: Any) -> bool:
    """None, NaN, pandas NA / NaT."""
    if value is None:
        return True
    if isinstance(value, float):
        return value != value
    pd = sys.modules.get("pandas")
    if pd is None:  # no pandas loaded: no pandas NA / NaT can exist (and listing need not import it)
        return False
    try:
        return bool(pd.isna(value))
    except (TypeError, ValueError):
        return False


def row_dict(row) -> dict[str, Any]:
    out = dict(row._mapping)
    if "extra" in out:
        out["extra"] = from_json(out["extra"])
    return out
