"""`ebtl recipes list|path`: the recipes and studies that ship with ebtl (ebtl_core.shipped)."""
from __future__ import annotations

import typer

from ebtl_cli.common import console, user_errors

recipes_app = typer.Typer(help="The shipped recipes and studies: list them, find their files.", no_args_is_help=True)


@recipes_app.command("list")
def list_shipped():
    """One line each: recipe or study, its name (what `ebtl teacher train`, `ebtl transfer` and
    `ebtl study run` accept in place of a path), the first sentence of its leading comment.
    Fragments (_*.yaml: settings other recipes extend) are left out."""
    with user_errors():
        from ebtl_core.shipped import shipped
        items = shipped()
        width = max((len(s.name) for s in items), default=0)
        for s in items:
            console.print(f"{s.kind:6s}  {s.name:<{width}s}  {s.description}".rstrip(), highlight=False, markup=False)


@recipes_app.command("path")
def path(name: str = typer.Argument(..., help="a shipped recipe or study, e.g. minigrid/demo or alt_goal_main "
                                              "(recipes/... or studies/... in front picks the kind)")):
    """Print the absolute path of a shipped recipe or study (to read it, or to extend it from your own)."""
    with user_errors():
        from ebtl_core.shipped import locate
        typer.echo(str(locate(name)))
