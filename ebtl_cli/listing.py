"""`ebtl list runs` and `ebtl show run`: read the results database, print tables, JSON or CSV."""
from __future__ import annotations

import json
import sys
from enum import Enum
from typing import Optional

import typer

from ebtl_cli.common import DbOption, UserError, check_method_filter, console, read_store, user_errors
from ebtl_cli.tags import TagFilterOption, tag_pairs, tags_text
from ebtl_core.errors import lookup_run

list_app = typer.Typer(help="List things in the results database.", no_args_is_help=True)
show_app = typer.Typer(help="Show one thing from the results database in detail.", no_args_is_help=True)


class Format(str, Enum):
    table = "table"
    json = "json"
    csv = "csv"


class RecordFormat(str, Enum):
    """One run's record (``show run``): nested, so no csv."""
    table = "table"
    json = "json"


#: above this many rows a table is printed as aligned plain text (rich takes ~2 ms per row)
RICH_MAX_ROWS = 100


def _cell(v) -> str:
    return "" if v is None or (isinstance(v, float) and v != v) else f"{v:.4g}" if isinstance(v, float) else str(v)


def print_frame(df, fmt: Format, title: str | None = None) -> None:
    if fmt is Format.json:
        typer.echo(df.to_json(orient="records", date_format="iso", indent=2))
    elif fmt is Format.csv:
        typer.echo(df.to_csv(index=False), nl=False)
    else:
        print_table(list(df.columns), list(df.itertuples(index=False)), title)


def print_table(columns: list, rows: list, title: str | None = None) -> None:
    """Rows (sequences of values in ``columns`` order) as a table: rich on a terminal, aligned plain
    text when piped or above RICH_MAX_ROWS rows. Needs no pandas."""
    if len(rows) > RICH_MAX_ROWS or not sys.stdout.isatty():
        text = [[str(c) for c in columns]] + [[_cell(v) for v in row] for row in rows]
        widths = [max(len(r[i]) for r in text) for i in range(len(text[0]))] if len(columns) else []
        lines = ([title] if title else []) + ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in text]
        typer.echo("\n".join(lines))
    else:
        from rich.table import Table
        table = Table(title=title)
        for col in columns:
            table.add_column(str(col))
        for row in rows:
            table.add_row(*(_cell(v) for v in row))
        console.print(table)


RUN_COLUMNS = ["id", "name", "kind", "method", "env", "seed", "status", "current_step", "total_steps", "created_at"]


@list_app.command("runs")
def list_runs(
    kind: Optional[str] = typer.Option(None, help="teacher | transfer"),
    status: Optional[str] = typer.Option(None, help="created | running | finished | failed | interrupted | stale (running, but no heartbeat for EBTL_STALE_S=120 s)"),
    recipe: Optional[str] = typer.Option(None, help="substring of the recipe path or run name, or a pattern such as 'alt-*'"),
    method: Optional[str] = typer.Option(None, help="transfer method"),
    env: Optional[str] = typer.Option(None, help="env label, e.g. minigrid-alt_goal-target (substring or pattern such as 'minigrid-*')"),
    tags: Optional[list[str]] = TagFilterOption,
    columns: Optional[str] = typer.Option(None, "--columns", "-c", help="the columns, comma-separated: run fields (id, name, "
                                          "method, seed, status, note, ...), tags or tag:KEY, results (auc, final_return, "
                                          "final_success, guided_fraction, correct_rate) and any dotted recipe key "
                                          "(ppo.lr, transfer.ebtl.q, ...); e.g. name,method,seed,ppo.lr,auc"),
    fmt: Format = typer.Option(Format.table, "--format", "-f", help="table | json | csv"),
    db: Optional[str] = DbOption,
):
    """List runs, newest last."""
    with user_errors():
        check_method_filter(method, db)
        tag_filter = tag_pairs(tags, bare=True)
        if columns is not None:
            return _list_columns(columns, fmt, db, dict(kind=kind, status=status, recipe=recipe, method=method, env=env,
                                                        tags=tag_filter))
        filters = dict(kind=kind, status=status, recipe=recipe, method=method, env=env, columns=RUN_COLUMNS,
                       tags=tag_filter or None)
        with read_store(db) as store:
            if fmt is Format.table:  # plain records: a table needs no pandas (~0.2 s to import)
                records = store.run_records(**filters)
            else:
                df = store.list_runs(**filters)
        if fmt is Format.table:
            print_table(RUN_COLUMNS, [[rec[c] for c in RUN_COLUMNS] for rec in records], title="runs")
        else:
            print_frame(df, fmt, title="runs")


def _list_columns(text: str, fmt: Format, db: Optional[str], filters: dict) -> None:
    """``list runs --columns``: the chosen run fields, tags, recipe keys and results (ebtl_core.analysis.columns)."""
    from ebtl_core.analysis import columns as cols
    try:
        names = cols.parse(text)
        read = cols.stored_columns(names)
        with read_store(db) as store:
            filters = {**filters, "tags": filters["tags"] or None, "columns": read}
            if fmt is Format.table:
                records = store.run_records(**filters)
            else:
                frame = store.list_runs(**filters)
                records = frame.to_dict("records")
            extra = cols.values(store, records, names)
    except cols.ColumnError as exc:
        raise UserError(f"--columns: {exc}") from None
    if fmt is Format.table:
        print_table(names, [[extra[c][i] if c in extra else rec[c] for c in names] for i, rec in enumerate(records)],
                    title="runs")
        return
    for name, cells in extra.items():
        frame[name] = cells
    print_frame(frame[names], fmt, title="runs")


@show_app.command("run")
def show_run(
    run: str = typer.Argument(..., help="run id or name"),
    fmt: RecordFormat = typer.Option(RecordFormat.table, "--format", "-f", help="table | json"),
    db: Optional[str] = DbOption,
):
    """A run's status, resolved recipe, evaluation curve, checkpoints and energy scores."""
    with user_errors():
        import numpy as np
        with read_store(db) as store:
            info = lookup_run(store, run)
            evals = store.evaluations(info["id"])
            ckpts = store.checkpoints(info["id"])
            scores = store.energy_scores(info["id"])
            segments = store.segments(info["id"])
            tags = store.tags(info["id"])
        energy = None
        if len(scores):
            qs = np.quantile(scores, [0.0, 0.1, 0.2, 0.5, 0.8, 0.9, 1.0])
            energy = {"count": int(len(scores)), "mean": float(scores.mean()),
                      "quantiles": {q: float(v) for q, v in zip(("0", "0.1", "0.2", "0.5", "0.8", "0.9", "1"), qs)}}
        if fmt is RecordFormat.json:
            # strict JSON: a non-finite float (tau = -inf for q = -1) is written as a string, e.g. "-inf"
            out = {k: (v.isoformat() if hasattr(v, "isoformat") else
                       str(v) if isinstance(v, float) and not np.isfinite(v) else v) for k, v in info.items()}
            out["evaluations"] = json.loads(evals.to_json(orient="records"))
            out["checkpoints"] = json.loads(ckpts.to_json(orient="records", date_format="iso"))
            out["tags"] = tags
            out["energy_scores"] = energy
            out["segments"] = [{**seg, "started_at": seg["started_at"].isoformat()} for seg in segments]
            typer.echo(json.dumps(out, indent=2, default=str))
            return
        fields = ["id", "name", "kind", "method", "env", "seed", "status", "stored_status", "current_step", "total_steps",
                  "teacher_run_id", "quantile", "tau", "recipe_path", "recipe_hash", "git_rev", "git_dirty", "device", "pid",
                  "host", "created_at", "started_at", "finished_at", "heartbeat_at", "error"]
        fields.insert(fields.index("stored_status") + 1, "note")
        from rich.table import Table
        from rich.text import Text
        table = Table(show_header=False, title=f"run {info['id']}")
        for f in fields:
            if f == "stored_status" and info.get(f) == info.get("status"):
                continue  # shown only when the run reads as stale
            if info.get(f) is not None:
                table.add_row(f, Text(str(info[f])))   # Text: a name, tag or note is not rich markup
            if f == "note" and tags:
                table.add_row("tags", Text(tags_text(tags)))
        console.print(table)
        if segments:
            from ebtl_core.provenance import platform_summary
            print_table(["segment", "from step", "started", "git", "platform"],
                        [(seg["idx"], f"{seg['start_step']:,}", seg["started_at"].strftime("%Y-%m-%d %H:%M:%S"),
                          (seg["git_rev"] or "-") + (" dirty" if seg["git_dirty"] else ""), platform_summary(seg["platform"]))
                         for seg in segments], title="where it trained (bit identity holds on one platform)")
        if not evals.empty:
            cols = [c for c in ("step", "episodes", "mean_return", "std_return", "success_rate") if c in evals.columns]
            print_frame(evals[cols], Format.table, title="evaluations (policy alone)")
        if not ckpts.empty:
            print_frame(ckpts[["step", "path", "sha256"]], Format.table, title="checkpoints")
        if energy:
            q = energy["quantiles"]
            console.print(f"energy scores of {energy['count']:,} training states: mean {energy['mean']:.3f}; "
                          + ", ".join(f"q{k}={v:.3f}" for k, v in q.items()), highlight=False)
        console.print("[bold]resolved recipe[/]")
        console.print(info["recipe_text"], highlight=False, markup=False)
