"""`ebtl env list` and `ebtl env show`: the named tasks of every env family, as text."""
from __future__ import annotations

import typer

from ebtl_cli.common import UserError, console, user_errors

env_app = typer.Typer(help="Inspect the environments.", no_args_is_help=True)


@env_app.command("list")
def list_envs():
    """Canonical task names: what `ebtl env show`, run labels, --env filters and the gymnasium ids
    (EBTL/<name>-v0) use."""
    from ebtl_cli.listing import print_table
    from ebtl_core.envs import tasks
    print_table(["name", "what"], [(name, fam.describe(fields) if fam.describe else "")
                                   for name, (fam, fields) in tasks().items()])


@env_app.command("show")
def show(
    name: str = typer.Argument(..., help="see `ebtl env list`, e.g. minigrid-locked_room-target or overcooked-simple-OTF-fromO"),
    seed: int = typer.Option(0, "--seed", min=0, help="reset seed"),
    steps: int = typer.Option(0, "--steps", min=0, help="random (valid) actions to take before showing"),
):
    """Print a text rendering of a task after a seeded reset (and optional random valid steps)."""
    with user_errors():
        import numpy as np
        from ebtl_core.envs import make_task, tasks
        known = tasks()
        if name not in known:
            from ebtl_core.errors import did_you_mean
            raise UserError(f"unknown env {name!r}{did_you_mean(name, known, n=1)}; see `ebtl env list`")
        fam, _ = known[name]
        env = make_task(name)
        rng = np.random.default_rng(seed)
        _, info = env.reset(seed=seed)
        for _ in range(steps):
            mask = info.get("action_mask")
            valid = np.flatnonzero(mask) if mask is not None else np.arange(env.action_space.n)
            _, _, term, trunc, info = env.step(int(rng.choice(valid)))
            if term or trunc:
                break
        console.print(fam.render_text(env), highlight=False, markup=False)
        if fam.legend:
            console.print(f"legend: {fam.legend}", highlight=False, markup=False, soft_wrap=True)
