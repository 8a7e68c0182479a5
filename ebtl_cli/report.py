"""`ebtl report ...`: tables rebuilt from the results database."""
from __future__ import annotations

from typing import Optional

import typer

from ebtl_cli.common import DbOption, console, user_errors
from ebtl_cli.listing import Format, print_frame

report_app = typer.Typer(help="Rebuild tables from the results database.", no_args_is_help=True)


@report_app.command("compare")
def compare(
    env: Optional[str] = typer.Option(None, help="env label of the target task, e.g. minigrid/alt_goal/target"),
    recipe: Optional[str] = typer.Option(None, help="substring of the recipe path or run name"),
    runs: Optional[list[str]] = typer.Option(None, "--run", help="explicit run ids or names (repeatable)"),
    per_run: bool = typer.Option(False, "--per-run", help="one row per run instead of mean/std over seeds"),
    fmt: Format = typer.Option(Format.table, "--format", "-f", help="table | json | csv"),
    db: Optional[str] = DbOption,
):
    """Compare transfer methods: area under the evaluation-return curve (mean return over training),
    final return, guided fraction and correct-guidance rate, mean and std over seeds."""
    with user_errors():
        from ebtl_core.analysis.tables import compare_methods, run_summaries, transfer_runs
        from ebtl_core.store import Store
        with Store.open(db) as store:
            chosen = transfer_runs(store, env=env, recipe=recipe, runs=runs)
            if chosen.empty:
                console.print("no finished transfer runs match; see `ebtl list runs --kind transfer`")
                return
            summaries = run_summaries(store, chosen)
        table = summaries if per_run else compare_methods(summaries)
        print_frame(table, fmt, title="transfer runs" if per_run else "methods over seeds")
