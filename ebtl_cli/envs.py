"""`ebtl env list` and `ebtl env show`: look at the environments as text."""
from __future__ import annotations

import typer

from ebtl_cli.common import UserError, console, user_errors

env_app = typer.Typer(help="Inspect the environments.", no_args_is_help=True)

MINIGRID = {f"minigrid-{task}-{variant}": (task, variant) for task in ("alt_goal", "locked_room") for variant in ("source", "target")}
OVERCOOKED = {f"overcooked-{layout}": layout for layout in ("simple", "ring")}


@env_app.command("list")
def list_envs():
    """Names accepted by `ebtl env show`."""
    for name in [*MINIGRID, *OVERCOOKED]:
        console.print(name)


@env_app.command("show")
def show(
    name: str = typer.Argument(..., help="see `ebtl env list`, e.g. minigrid-locked_room-target or overcooked-simple"),
    seed: int = typer.Option(0, "--seed", min=0, help="reset seed"),
    steps: int = typer.Option(0, "--steps", min=0, help="random (valid) actions to take before showing"),
):
    """Print a text rendering of an environment after a seeded reset (and optional random steps)."""
    with user_errors():
        import numpy as np
        rng = np.random.default_rng(seed)
        if name in MINIGRID:
            from ebtl_core.envs.fourrooms import FourRoomsEnv, render_text
            task, variant = MINIGRID[name]
            env = FourRoomsEnv(task=task, variant=variant)
            env.reset(seed=seed)
            for _ in range(steps):
                valid = np.flatnonzero(env.action_mask())
                _, _, term, trunc, _ = env.step(int(rng.choice(valid)))
                if term or trunc:
                    break
            console.print(render_text(env), highlight=False, markup=False)
        elif name in OVERCOOKED:
            from ebtl_core.envs.overcooked import OvercookedConfig, OvercookedGymEnv, render_text
            cfg = OvercookedConfig(layout=OVERCOOKED[name], ingredients=["onion", "tomato", "fish"],
                                   recipes=["onion", "tomato", "fish"], shaping_horizon=1, num_envs=1)
            env = OvercookedGymEnv(cfg, seed=seed)
            env.reset(seed=seed)
            for _ in range(steps):
                env.step(int(rng.integers(env.action_space.n)))
            console.print(render_text(env), highlight=False, markup=False)
        else:
            raise UserError(f"unknown env {name!r}; choose one of: {', '.join([*MINIGRID, *OVERCOOKED])}")
