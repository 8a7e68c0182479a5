"""`ebtl export TABLE`: the results database as CSV or Parquet files, for pandas users.

One file per call: ``runs`` (one row per run, every column; with ``--study`` also its item and axis
values), or a per-run table (``evaluations``, ``episodes``, ``steps``, ``metrics``) of every selected
run, each row carrying ``run_id`` and ``run`` (the name) so the runs concatenate in one frame and join
with the ``runs`` file on ``id``. Runs are read one at a time (the steps table in windows of
global steps), appended to the file as they come, so memory stays bounded however many steps there
are. The file appears whole or not at all: it is written to a temporary file next to it and renamed;
an existing ``--out`` is replaced (with ``--force``) only when it is a regular file. In CSV a text
cell that a spreadsheet would run as a formula (``=``, ``+``, ``-``, ``@`` first) starts with a
single quote (``neutralised``); Parquet keeps every value as it is.

Read-only (``common.read_store``) and torch-free; pandas is imported when the command runs,
not when the CLI starts."""
from __future__ import annotations

import json
import os
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Iterator, Optional

import typer

from ebtl_cli.common import DbOption, UserError, check_method_filter, check_out_file, console, no_space, read_store, user_errors
from ebtl_cli.tags import TagFilterOption, tag_pairs

if TYPE_CHECKING:
    import pandas as pd


class Table(str, Enum):
    runs = "runs"
    evaluations = "evaluations"
    episodes = "episodes"
    steps = "steps"
    metrics = "metrics"


class FileFormat(str, Enum):
    csv = "csv"
    parquet = "parquet"


#: global steps per query of the steps table: about this many rows (one batch of envs more at most) in memory at once
STEP_WINDOW = 1 << 17
PARQUET_HINT = ("--format parquet needs pyarrow: pip install 'ebtl[parquet]' (in a checkout: "
                ".venv/bin/pip install -c constraints.txt -e '.[parquet]')")
#: what an --out name says about its format when --format is not given
SUFFIXES = {".csv": FileFormat.csv, ".parquet": FileFormat.parquet, ".pq": FileFormat.parquet}


def export(
    table: Table = typer.Argument(..., help="runs | evaluations | episodes | steps | metrics"),
    out: Path = typer.Option(..., "--out", "-o", help="file to write (refused if it exists, unless --force)"),
    fmt: Optional[FileFormat] = typer.Option(None, "--format", "-f",
                                             help="csv | parquet (default: from the --out suffix: .csv, .parquet or .pq; "
                                                  "another suffix is refused, none is csv)"),
    kind: Optional[str] = typer.Option(None, help="teacher | transfer"),
    status: Optional[str] = typer.Option(None, help="created | running | finished | failed | interrupted | stale"),
    recipe: Optional[str] = typer.Option(None, help="substring of the recipe path or run name, or a pattern such as 'alt-*'"),
    method: Optional[str] = typer.Option(None, help="transfer method"),
    env: Optional[str] = typer.Option(None, help="env label (substring or pattern), e.g. minigrid-alt_goal-target"),
    runs: Optional[list[str]] = typer.Option(None, "--run", help="only these runs, by id or name (repeatable)"),
    study: Optional[Path] = typer.Option(None, "--study", help="only a study file's finished runs (`ebtl study run`)"),
    tags: Optional[list[str]] = TagFilterOption,
    columns: Optional[str] = typer.Option(None, "--columns", "-c", help="runs only: exactly these columns, comma-separated, "
                                          "as `ebtl list runs --columns` names them (run fields, tags, tag:KEY, auc, "
                                          "final_return, final_success, guided_fraction, correct_rate, dotted recipe keys)"),
    recipe_columns: bool = typer.Option(False, "--recipe-columns", help="runs only: every run field, then tags and every key "
                                        "of the runs' resolved recipes as a column of its own (ppo.lr, transfer.ebtl.q, ...)"),
    force: bool = typer.Option(False, "--force", help="overwrite an existing --out"),
    db: Optional[str] = DbOption,
):
    """Write a table of the results database to a CSV or Parquet file, one row per run (runs) or per
    record with run_id and run columns (the others). The filters select runs as `ebtl list runs` does
    and combine: every one given must match."""
    with user_errors():
        if fmt is None:
            suffix = out.suffix.lower()
            if suffix and suffix not in SUFFIXES:
                raise UserError(f"--out {out}: ebtl export writes CSV or Parquet, not {suffix!r} files; name it "
                                f"{out.with_suffix('.csv').name} or {out.with_suffix('.parquet').name}, or pass --format")
            fmt = SUFFIXES.get(suffix, FileFormat.csv)
        if fmt is FileFormat.parquet:
            try:
                import pyarrow  # noqa: F401
                import pyarrow.parquet  # noqa: F401
            except ImportError:
                # echoed, not through rich: its markup would eat the "[parquet]"
                typer.echo(f"error: {PARQUET_HINT}", err=True)
                raise typer.Exit(1) from None
        if (columns is not None or recipe_columns) and table is not Table.runs:
            raise UserError(f"--columns and --recipe-columns are for `ebtl export runs`, not {table.value}")
        if columns is not None and recipe_columns:
            raise UserError("give --columns or --recipe-columns, not both")
        tag_filter = tag_pairs(tags, bare=True)
        _check_out(out, force)
        check_method_filter(method, db)
        with read_store(db) as store:
            chosen = select_runs(store, kind=kind, status=status, recipe=recipe, method=method, env=env,
                                 runs=runs, study=study, tags=tag_filter)
            if columns is not None or recipe_columns:
                chosen = _run_columns(store, chosen, columns)
            try:
                rows = _write_atomic(_frames(store, table, chosen), out, fmt, force)
            except KeyboardInterrupt:  # not user_errors' message, which is about training runs
                typer.echo(f"interrupted: {out} was not written", err=True)
                raise typer.Exit(130) from None
            except OSError as exc:
                if no_space(exc):
                    raise UserError(f"no space left on the device while writing {out}; nothing was written") from None
                raise UserError(f"cannot write {out}: {exc.strerror or exc}") from None
        console.print(f"wrote {out}: {rows:,} rows of {table.value} from {len(chosen)} run{'s' * (len(chosen) != 1)}",
                      highlight=False)


def select_runs(store, *, kind=None, status=None, recipe=None, method=None, env=None, runs=None, study=None,
                tags=None) -> "pd.DataFrame":
    """The runs the filters pick (oldest first, every run column): ``list_runs`` filters (``tags``:
    {key: value or None}), then only ``runs`` (ids or names) and only a study's finished runs, with the
    study's ``item`` and ``axis:<key>`` columns. A one-line error when none match."""
    chosen = store.list_runs(kind=kind, status=status, recipe=recipe, method=method, env=env, tags=tags or None)
    if runs:
        from ebtl_core.errors import lookup_run
        ids = [int(lookup_run(store, r)["id"]) for r in runs]  # an unknown run is a one-line error
        chosen = chosen[chosen["id"].isin(ids)]
    if study is not None:
        from ebtl_core.studies import load_study, study_runs
        of_study = study_runs(load_study(study), store)
        if of_study.empty:
            raise UserError(f"study {study} has no finished runs yet; `ebtl study status {study}` shows it")
        extra = ["id", *[c for c in of_study.columns if c == "item" or str(c).startswith("axis:")]]
        chosen = chosen.merge(of_study[extra].drop_duplicates("id"), on="id", how="inner")
    if chosen.empty:
        raise UserError("no runs match; see `ebtl list runs`")
    return chosen.reset_index(drop=True)


def _run_columns(store, chosen: "pd.DataFrame", columns: Optional[str]) -> "pd.DataFrame":
    """The runs file's columns: ``columns`` (``ebtl_core.analysis.columns``), or (None: --recipe-columns)
    every run field, ``tags`` and every recipe key; a study's item and axis columns stay at the end."""
    from ebtl_core.analysis import columns as cols
    records = chosen.to_dict("records")
    study = [c for c in chosen.columns if c == "item" or str(c).startswith("axis:")]
    try:
        if columns is None:
            names = [c for c in chosen.columns if c not in study] + [cols.TAGS]
            names += [k for k in cols.recipe_keys(cols.configs_of(records)) if k not in names]
        else:
            names = cols.parse(columns)
        extra = cols.values(store, records, names)
    except cols.ColumnError as exc:
        raise UserError(f"--columns: {exc}") from None
    missing = [n for n in names if n not in extra and n not in chosen.columns]
    if missing:   # a stored run field list_runs did not read: cannot happen, every one is read
        raise UserError(f"--columns: no column {missing[0]!r}")
    out = chosen[[n for n in names if n not in extra]].copy()
    for name, cells in extra.items():
        out[name] = cells
    return out[[*names, *(c for c in study if c not in names)]]


def _frames(store, table: Table, chosen: "pd.DataFrame") -> Iterator["pd.DataFrame"]:
    """The table as a sequence of frames (the first one even when empty: it fixes the columns)."""
    if table is Table.runs:
        yield _json_text(chosen)
        return
    first = True
    for run in chosen[["id", "name", "current_step", "total_steps"]].to_dict("records"):
        for frame in _run_frames(store, table, run):
            if first or len(frame):
                yield _with_run(frame, run)
                first = False


def _run_frames(store, table: Table, run: dict) -> Iterator["pd.DataFrame"]:
    rid = int(run["id"])
    if table is Table.evaluations:
        yield store.evaluations(rid)
    elif table is Table.episodes:
        yield store.episodes(rid)
    elif table is Table.metrics:
        yield store.metrics(rid)
    else:  # steps: windows of global steps, so one run's records are never all in memory at once
        last = max(int(run["current_step"] or 0), int(run["total_steps"] or 0))
        starts = list(range(0, last + 1, STEP_WINDOW))
        for i, start in enumerate(starts):
            yield store.steps(rid, start=start if i else None, stop=None if i == len(starts) - 1 else start + STEP_WINDOW)


def _with_run(frame: "pd.DataFrame", run: dict) -> "pd.DataFrame":
    frame = frame.drop(columns=["run_id"], errors="ignore")
    frame.insert(0, "run", run["name"])
    frame.insert(0, "run_id", int(run["id"]))
    frame["run"] = frame["run"].astype(object)
    return _json_text(frame)


def _json_text(frame: "pd.DataFrame") -> "pd.DataFrame":
    """Cells of one type per column: ``extra`` (JSON, read back as Python objects) as its JSON text
    again, and any other non-text value of a text column (a study's list-valued axis) as JSON text."""
    text = [c for c, dtype in frame.dtypes.items() if dtype == object]
    if not text:
        return frame
    frame = frame.copy()
    for col in text:
        values = frame[col].tolist()
        if col == "extra":
            values = [None if _missing(v) else json.dumps(v, default=str) for v in values]
        elif any(not isinstance(v, str) and not _missing(v) for v in values):
            values = [None if _missing(v) else v if isinstance(v, str) else json.dumps(v, default=str) for v in values]
        else:
            continue
        frame[col] = _objects(values)
    return frame


def _missing(v) -> bool:
    return v is None or (isinstance(v, float) and v != v)


def _objects(values: list):
    import pandas as pd
    return pd.Series(values, dtype=object).to_numpy(dtype=object)


def _check_out(out: Path, force: bool) -> None:
    """--out is new, or a regular file and --force: a directory, FIFO, device, socket or symbolic link
    is never replaced (``check_out_file``), with or without --force."""
    check_out_file(out)
    if out.exists() and not force:
        raise UserError(f"{out} exists; pass --force to overwrite it")


def _write_atomic(frames: Iterator["pd.DataFrame"], out: Path, fmt: FileFormat, force: bool) -> int:
    """Write the frames to a temporary file in ``out``'s directory, then rename it to ``out``; the
    temporary file is removed on any failure (Ctrl-C included). Returns the number of rows."""
    import tempfile
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
    os.close(fd)
    try:
        rows = _write_csv(frames, tmp) if fmt is FileFormat.csv else _write_parquet(frames, tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # as a plain open() would make it (mkstemp makes it 0600)
        _check_out(out, force)  # someone else may have made it meanwhile
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return rows


#: a text cell starting with one of these is read as a formula by spreadsheets (CSV injection)
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def neutralised(frame: "pd.DataFrame") -> "pd.DataFrame":
    """The frame with every text cell that starts like a spreadsheet formula (``=``, ``+``, ``-``,
    ``@``, a tab or a carriage return) prefixed with a single quote, as OWASP advises, so a run named
    ``=HYPERLINK(...)`` opens as text. Numbers are left alone (a negative number is a number); a
    reader that wants the original text strips the one leading quote of such cells."""
    text = [c for c, dtype in frame.dtypes.items() if dtype == object]
    if not text:
        return frame
    frame = frame.copy()
    for col in text:
        values = frame[col].tolist()
        if any(isinstance(v, str) and v.startswith(FORMULA_STARTS) for v in values):
            frame[col] = _objects(["'" + v if isinstance(v, str) and v.startswith(FORMULA_STARTS) else v for v in values])
    return frame


def _write_csv(frames: Iterator["pd.DataFrame"], path: str) -> int:
    rows, columns = 0, None
    with open(path, "w", newline="", encoding="utf-8") as f:
        for frame in frames:
            if columns is None:
                columns = list(frame.columns)
            frame = neutralised(frame.reindex(columns=columns))
            frame.to_csv(f, index=False, header=rows == 0 and f.tell() == 0)
            rows += len(frame)
    return rows


def _arrow_schema(frame: "pd.DataFrame"):
    """The Parquet schema of a table, from the first frame's dtypes (fixed by the database's column
    types, not by the values; pandas metadata kept, so nullable ints and booleans read back as such):
    text columns are strings even when the first run has only NULLs, timestamps microseconds."""
    import pandas as pd
    import pyarrow as pa
    schema = pa.Schema.from_pandas(frame, preserve_index=False)
    for i, field in enumerate(schema):
        dtype = frame.dtypes[field.name]
        if dtype == object or isinstance(dtype, pd.StringDtype) or pa.types.is_null(field.type):
            schema = schema.set(i, pa.field(field.name, pa.string()))
        elif pa.types.is_timestamp(field.type):
            schema = schema.set(i, pa.field(field.name, pa.timestamp("us", tz=field.type.tz)))
    return schema


def _write_parquet(frames: Iterator["pd.DataFrame"], path: str) -> int:
    import pyarrow as pa
    import pyarrow.parquet as pq
    rows, writer, schema = 0, None, None
    try:
        for frame in frames:
            if writer is None:
                schema = _arrow_schema(frame)
                writer = pq.ParquetWriter(path, schema)
            frame = frame.reindex(columns=schema.names)
            writer.write_table(pa.Table.from_pandas(frame, schema=schema, preserve_index=False))
            rows += len(frame)
    finally:
        if writer is not None:
            writer.close()
    return rows
