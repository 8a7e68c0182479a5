"""Step records as compressed columnar blocks (the ``step_blocks`` table, revision 0006).

A block holds a run's step rows for one stretch of global steps: each column a typed Arrow array in
one Arrow IPC stream compressed with zstd. Measured on a MiniGrid and an Overcooked EBTL student
(docs/benchmarks.md): ~5 bytes a step at 8,192 rows a block, where a row of the old ``steps`` table
cost 55-70, and decoding runs at ~20M rows/s; Parquet was a little smaller and 2-4x slower to read.

What a block stores, and what it does not:

- ``global_step`` and ``env_index`` are not stored when the rows have the rollout's shape (time-major:
  ``n`` env copies per time step, ``env_index`` 0..n-1, ``global_step`` rising by a fixed stride per
  time step): the block's (start, n, stride) gives them back. Rows of any other shape keep them.
- such blocks store their rows env copy by env copy (each copy's steps in time order): an env's phi,
  episode step, cell and the schedule's delta change little from one step to the next, so this order
  compresses ~1.6x better than the rollout's (measured: phi 2.4 -> 1.6 bytes, episode_step 0.6 -> 0.04).
- floats (phi, tau, delta, reward) are float32 when that is lossless for the whole block (what a
  network or an env produced in float32), float64 otherwise: the values read back are always the
  values written. Constant columns (tau) cost a few bytes after compression.
- integers take the smallest type that holds the block's values; flags are bits; NULL stays NULL
  (Arrow validity bitmaps): a teacher has no guided, a method without a gate no tau.

``FORMAT`` is written with each block, so a later layout can be read beside this one.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from ebtl_core.store.models import STEP_COLUMNS, STEP_REQUIRED as REQUIRED

FORMAT = 1
_FLOATS = {"phi", "tau", "delta", "reward"}
_FLAGS = {"in_distribution", "guided", "familiar", "correct", "done"}
#: The step columns, in their frame order, with their kind: i integer, f float, b flag.
COLUMNS: dict[str, str] = {c: "f" if c in _FLOATS else "b" if c in _FLAGS else "i" for c in STEP_COLUMNS}
#: the numpy dtype a column of each kind is read back as (NULLs aside)
DTYPES = {"i": np.int64, "f": np.float64, "b": bool}
KEYS = ("global_step", "env_index")


class BlockError(ValueError):
    """Step columns that cannot be stored (one line, naming the column)."""


def _pa():
    import pyarrow as pa
    return pa


# ------------------------------------------------------------------ input: columns -> checked arrays

def _host(value: Any) -> Any:
    if hasattr(value, "detach") and hasattr(value, "cpu"):  # a torch tensor on any device
        return value.detach().cpu().numpy()
    return value


def _checked(what: str, name: str, kind: str, value: Any, n: int) -> tuple[np.ndarray, np.ndarray | None]:
    """One column as (values, null mask or None), typed by its kind; errors name the column."""
    arr = np.asarray(value)
    if arr.ndim == 0:
        arr = np.broadcast_to(arr, (n,))
    if arr.ndim != 1 or arr.shape[0] != n:
        raise BlockError(f"{what}: column '{name}' must be 1-D with {n} values like the others, got shape "
                         f"{tuple(np.shape(value))}")
    mask = None
    if arr.dtype.kind == "O":  # None entries are NULL
        mask = np.equal(arr, None)
        filled = np.where(mask, 0, arr)
        try:
            arr = filled.astype(DTYPES[kind])
        except (TypeError, ValueError):
            raise BlockError(f"{what}: column '{name}' holds values that are not {_KIND_NAMES[kind]}") from None
        if not mask.any():
            mask = None
    elif arr.dtype.kind not in "biuf":
        raise BlockError(f"{what}: column '{name}' must be {_KIND_NAMES[kind]}, got dtype {arr.dtype}")
    if arr.dtype.kind == "f" and kind != "f":
        nan = np.isnan(arr)
        if kind == "i" and (not np.all(np.isfinite(arr[~nan])) or not np.all(arr[~nan] == np.round(arr[~nan]))):
            raise BlockError(f"{what}: column '{name}' must hold integers, got {arr.dtype} values")
        if nan.any():
            mask = nan if mask is None else mask | nan
            arr = np.where(nan, 0, arr)
        arr = arr.astype(np.int64) if kind == "i" else arr != 0
    elif kind == "f":
        arr = arr.astype(np.float64, copy=False) if arr.dtype.kind != "f" else arr
        nan = np.isnan(arr)
        if nan.any():
            mask = nan if mask is None else mask | nan
    elif kind == "b":
        arr = arr != 0 if arr.dtype.kind != "b" else arr
    else:
        arr = arr.astype(np.int64, copy=False)
    if mask is not None and name in REQUIRED:
        raise BlockError(f"{what}: column '{name}' has missing values (NaN or None) but may not be NULL")
    return arr, mask


_KIND_NAMES = {"i": "integers", "f": "numbers", "b": "booleans"}


def check_columns(what: str, columns: Mapping[str, Any], extras: Mapping[str, str] | None = None
                  ) -> tuple[dict[str, tuple[np.ndarray, np.ndarray | None]], int]:
    """Validate ``add_steps`` input: known names, required ones present, one length, types; returns
    ({name: (values, null mask)}, row count). A column given as None is NULL (left out). ``extras``:
    a method's own fields (``Method.step_fields``, name -> kind), stored beside the standard ones."""
    columns = {k: _host(v) for k, v in columns.items()}
    kinds = {**COLUMNS, **{k: v for k, v in (extras or {}).items() if k not in COLUMNS}}
    unknown = sorted(set(columns) - set(kinds))
    if unknown:
        raise BlockError(f"{what}: unknown column(s) {', '.join(unknown)}; known: {', '.join(sorted(kinds))}")
    missing = [c for c in REQUIRED if columns.get(c) is None]
    if missing:
        raise BlockError(f"{what}: missing required column(s) {', '.join(missing)}")
    n = None
    for name, value in columns.items():
        if value is None or np.ndim(value) == 0:
            continue
        length = int(np.shape(value)[0])
        if n is None:
            n = length
        elif length != n:
            raise BlockError(f"{what}: columns have different lengths ({n} and {length} for '{name}')")
    if n is None:
        raise BlockError(f"{what}: at least one column must be an array (all values were scalars)")
    return {name: _checked(what, name, kinds[name], columns[name], n) for name in kinds if columns.get(name) is not None}, n


# ------------------------------------------------------------------ the block: encode / decode

def _layout(global_step: np.ndarray, env_index: np.ndarray) -> tuple[int, int] | None:
    """(copies per time step, stride of global_step per time step) when the rows are time-major
    rollout rows, else None (the keys are then stored)."""
    rows = len(global_step)
    n = int(env_index.max()) + 1 if rows else 0
    if rows == 0 or rows % n or not np.array_equal(env_index, np.tile(np.arange(n), rows // n)):
        return None
    per_step = global_step.reshape(-1, n)
    if not (per_step == per_step[:, :1]).all():
        return None
    starts = per_step[:, 0]
    stride = int(starts[1] - starts[0]) if len(starts) > 1 else 1
    if stride <= 0 or not np.array_equal(starts, starts[0] + stride * np.arange(len(starts))):
        return None
    return n, stride


_INT_TYPES = (np.int8, np.int16, np.int32, np.int64)


def _smallest_int(values: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """``values`` in the smallest integer type that holds the (non-NULL) ones."""
    v = values if mask is None else values[~mask]
    lo, hi = (int(v.min()), int(v.max())) if v.size else (0, 0)
    for dtype in _INT_TYPES:
        info = np.iinfo(dtype)
        if info.min <= lo and hi <= info.max:
            return values.astype(dtype)
    return values


def kind_of(values: np.ndarray) -> str:
    return "f" if values.dtype.kind == "f" else "b" if values.dtype.kind == "b" else "i"


def _arrow(name: str, values: np.ndarray, mask: np.ndarray | None):
    pa = _pa()
    kind = COLUMNS.get(name) or kind_of(values)
    if kind == "f":
        f32 = values.astype(np.float32)
        with np.errstate(invalid="ignore"):
            lossless = np.array_equal(f32.astype(np.float64), values, equal_nan=True)
        return pa.array(f32 if lossless else values, mask=mask)
    if kind == "b":
        return pa.array(values, type=pa.bool_(), mask=mask)
    return pa.array(_smallest_int(values, mask), mask=mask)


def sort_rows(cols: dict[str, tuple[np.ndarray, np.ndarray | None]]) -> dict[str, tuple[np.ndarray, np.ndarray | None]]:
    """The rows in (global_step, env_index) order (the order every reader gets)."""
    g, e = cols["global_step"][0], cols["env_index"][0]
    if len(g) < 2 or (np.all(g[1:] >= g[:-1]) and np.all((g[1:] > g[:-1]) | (e[1:] > e[:-1]))):
        return cols
    order = np.lexsort((e, g))
    return {k: (v[order], None if m is None else m[order]) for k, (v, m) in cols.items()}


def encode(cols: dict[str, tuple[np.ndarray, np.ndarray | None]], compress: bool = True) -> tuple[bytes, dict[str, int]]:
    """Sorted, checked columns -> (block bytes, block facts: start, stop, rows, envs, stride and the
    guidance counts that ``guidance_counts`` sums without decoding). ``compress=False`` for the small
    per-rollout blocks that are merged (and compressed) later: zstd's set-up per column buffer costs
    more than it saves on a few hundred rows."""
    pa = _pa()
    g, e = cols["global_step"][0], cols["env_index"][0]
    rows = len(g)
    layout = _layout(g, e)
    if layout is None:
        stored = cols
    else:  # env-major: row j of the block is copy j // T at time step j % T
        n = layout[0]
        order = np.arange(rows).reshape(rows // n, n).T.ravel()
        stored = {k: (v[order], None if m is None else m[order]) for k, (v, m) in cols.items() if k not in KEYS}
    fields = {name: _arrow(name, v, m) for name, (v, m) in stored.items()}
    table = pa.table(fields)
    meta = {"format": str(FORMAT)}
    if layout is not None:
        meta.update(envs=str(layout[0]), stride=str(layout[1]), start=str(int(g[0])), order="env")
    table = table.replace_schema_metadata(meta)
    sink = pa.BufferOutputStream()
    options = pa.ipc.IpcWriteOptions(compression="zstd" if compress else None)
    with pa.ipc.new_stream(sink, table.schema, options=options) as writer:
        writer.write_table(table)
    guided = cols.get("guided")
    familiar = cols.get("familiar")
    is_guided = np.zeros(rows, bool) if guided is None else guided[0] & (True if guided[1] is None else ~guided[1])
    is_familiar = np.zeros(rows, bool) if familiar is None else familiar[0] & (True if familiar[1] is None else ~familiar[1])
    facts = {
        "start_step": int(g[0]), "stop_step": int(g[-1]) + 1, "rows": rows,
        "recorded": 0 if guided is None else int(rows - (0 if guided[1] is None else guided[1].sum())),
        "guided": int(is_guided.sum()), "correct": int((is_guided & is_familiar).sum()),
        "incorrect": int((is_guided & ~is_familiar).sum()), "familiar": int(is_familiar.sum()),
    }
    return sink.getvalue().to_pybytes(), facts


def _arrow_kind(arrow_type) -> str:
    pa = _pa()
    return "f" if pa.types.is_floating(arrow_type) else "b" if pa.types.is_boolean(arrow_type) else "i"


def field_kinds(blob: bytes) -> dict[str, str]:
    """The columns a block holds beyond the standard ones (a method's own fields), with their kinds."""
    pa = _pa()
    schema = pa.ipc.open_stream(pa.py_buffer(blob)).schema
    return {f.name: _arrow_kind(f.type) for f in schema if f.name not in COLUMNS}


def decode(blob: bytes, columns: Sequence[str], extras: bool = False) -> dict[str, tuple[np.ndarray, np.ndarray | None]]:
    """One block's ``columns`` (key columns included when asked) as (values, null mask or None);
    a column the block does not hold comes back all NULL. ``extras``: every column the block holds
    beyond the standard ones (a method's own fields) too."""
    pa = _pa()
    buf = pa.py_buffer(blob)
    schema = pa.ipc.open_stream(buf).schema
    meta = {k.decode(): v.decode() for k, v in (schema.metadata or {}).items()}
    if int(meta.get("format", 0)) != FORMAT:
        raise BlockError(f"a step block of format {meta.get('format')!r}; this ebtl reads format {FORMAT}: upgrade ebtl")
    if extras:
        columns = [*columns, *(n for n in schema.names if n not in COLUMNS and n not in columns)]
    present = [name for name in columns if name in schema.names]
    # decompress only the columns asked for
    options = pa.ipc.IpcReadOptions(included_fields=[schema.get_field_index(name) for name in present])
    table = pa.ipc.open_stream(buf, options=options).read_all()
    rows = table.num_rows
    envs = int(meta["envs"]) if "envs" in meta else None
    out = {}
    for name in columns:
        if name in KEYS and envs is not None:
            stride, start = int(meta["stride"]), int(meta["start"])
            out[name] = (np.repeat(start + stride * np.arange(rows // envs, dtype=np.int64), envs) if name == "global_step"
                         else np.tile(np.arange(envs, dtype=np.int64), rows // envs), None)
            continue
        if name not in present:
            out[name] = (np.zeros(rows, dtype=DTYPES[COLUMNS.get(name, "f")]),
                         np.ones(rows, bool))
            continue
        col = table.column(name).combine_chunks()
        mask = col.is_null().to_numpy(zero_copy_only=False) if col.null_count else None
        kind = COLUMNS.get(name) or _arrow_kind(col.type)
        if kind != "f" and mask is not None:
            col = col.fill_null(False if kind == "b" else 0)
        raw = col.to_numpy(zero_copy_only=False)  # floats: nulls read NaN
        dtype = DTYPES[kind]
        if meta.get("order") == "env":  # back to the rollout's order, converting in the same pass:
            values = np.empty(rows, dtype)   # stored row c * T + t is (t, c)
            values.reshape(rows // envs, envs)[:] = raw.reshape(envs, rows // envs).T
            if mask is not None:
                mask = mask.reshape(envs, rows // envs).T.ravel()
        else:
            values = raw.astype(dtype, copy=False)
        out[name] = (values, mask)
    return out


def frame(parts: list[dict[str, tuple[np.ndarray, np.ndarray | None]]], columns: Sequence[str],
          extras: Mapping[str, str] | None = None):
    """Decoded blocks -> one DataFrame with the store's step dtypes: int64 for required integers,
    Int64 for nullable ones, float64 (NULL as NaN), bool for done, pandas 'boolean' for nullable flags."""
    import pandas as pd
    data = {}
    kinds = {**(extras or {}), **COLUMNS}
    for name in columns:
        values = np.concatenate([p[name][0] for p in parts]) if parts else np.zeros(0, DTYPES[kinds[name]])
        masks = [p[name][1] for p in parts]
        mask = None if all(m is None for m in masks) else np.concatenate(
            [np.zeros(len(p[name][0]), bool) if m is None else m for p, m in zip(parts, masks)])
        kind = kinds[name]
        values = values.astype(DTYPES[kind], copy=False)
        if kind == "f":
            if mask is not None:
                values = values.copy()
                values[mask] = np.nan
            data[name] = values
        elif name not in REQUIRED and kind == "b":
            data[name] = pd.arrays.BooleanArray(values, np.zeros(len(values), bool) if mask is None else mask)
        elif name not in REQUIRED:
            data[name] = pd.arrays.IntegerArray(values, np.zeros(len(values), bool) if mask is None else mask)
        else:
            data[name] = values
    # copy=False: the arrays are fresh already, and a frame of them need not be consolidated (a copy)
    return pd.DataFrame(data, index=pd.RangeIndex(len(next(iter(data.values()))) if data else 0), copy=False)


def select(part: dict[str, tuple[np.ndarray, np.ndarray | None]], keep: np.ndarray) -> dict:
    return {k: (v[keep], None if m is None else m[keep]) for k, (v, m) in part.items()}
