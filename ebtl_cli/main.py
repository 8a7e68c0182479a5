"""The `ebtl` command line: a thin typer app over ebtl_core (one module per command group)."""
from __future__ import annotations

import typer

from ebtl_cli import envs, export, listing, recipes, report, study, tags, training
from ebtl_cli import render, ui

app = typer.Typer(
    name="ebtl",
    help="Energy-Based Transfer Learning: train teachers, transfer to students, report from the results database.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _version(value: bool) -> None:
    if value:
        from ebtl_core.provenance import version_text
        typer.echo(version_text())
        raise typer.Exit()


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="print the version and git revision (dirty: uncommitted changes) and exit")):
    """Energy-Based Transfer Learning: train teachers, transfer to students, report from the results database."""

app.add_typer(training.teacher_app, name="teacher")
app.command("transfer")(training.transfer)
app.command("resume")(training.resume)
app.command("reproduce")(training.reproduce)
app.add_typer(study.study_app, name="study")
app.add_typer(listing.list_app, name="list")
app.add_typer(listing.show_app, name="show")
app.add_typer(report.report_app, name="report")
app.add_typer(envs.env_app, name="env")
app.add_typer(recipes.recipes_app, name="recipes")
app.command("export")(export.export)
app.command("render")(render.render)
app.command("ui")(ui.ui)
app.command("tag")(tags.tag)
app.command("note")(tags.note)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
