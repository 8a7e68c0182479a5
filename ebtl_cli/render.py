"""`ebtl render RUN --out DIR|file.gif`: a checkpoint's policy played out, as PNG frames or a GIF."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ebtl_cli.common import DbOption, UserError, console, db_location, read_store, user_errors


def render(
    run: str = typer.Argument(..., help="run id or name"),
    out: Path = typer.Option(..., "--out", "-o", help="a folder (one PNG per frame) or a file ending in .gif (one animated GIF)"),
    step: Optional[int] = typer.Option(None, "--step", min=0, help="the checkpoint's step (default: the run's newest checkpoint)"),
    episodes: int = typer.Option(1, "--episodes", min=1, max=100, help="episodes to play (reset seeds SEED, SEED+1, ...)"),
    seed: int = typer.Option(0, "--seed", min=0, help="reset seed of the first episode"),
    actions: Optional[str] = typer.Option(None, "--actions", help="sample | greedy (default: the recipe's train.eval_actions)"),
    fps: float = typer.Option(6.0, "--fps", min=0.5, max=60.0, help="GIF frames per second"),
    force: bool = typer.Option(False, "--force", help="write into a folder that is not empty / replace an existing GIF"),
    db: Optional[str] = DbOption,
):
    """Play a run's policy from a checkpoint (sha256-verified, loaded tensors-only) in its env, acting
    alone as in an evaluation, and save what the env shows: RGB pictures where the env renders them
    (MiniGrid, Overcooked), else its text picture per state (.txt files; no GIF)."""
    with user_errors():
        gif = out.suffix.lower() == ".gif"
        if not gif and out.suffix and not out.is_dir():
            raise UserError(f"--out {out}: give a folder (one PNG per frame) or a file ending in .gif")
        if gif and out.exists() and not force:
            raise UserError(f"--out {out} exists; pass --force to replace it")
        if not gif and out.is_dir() and any(out.iterdir()) and not force:
            raise UserError(f"--out {out} is a folder that is not empty; choose another or pass --force")
        if actions is not None and actions not in ("sample", "greedy"):
            raise UserError(f"--actions {actions!r}: use sample or greedy")
        import torch
        torch.set_num_threads(1)   # one observation at a time: more threads only wait on each other
        from ebtl_core import render as rendering
        with read_store(db) as store:
            r = rendering.rollout(store, run, step=step, episodes=episodes, seed=seed, actions=actions, need_rgb=gif)
            where = db_location(store)
        if r.note:
            console.print(f"note: {r.note}", highlight=False, markup=False, soft_wrap=True)
        if gif:
            rendering.write_gif(r, out, fps=fps)
            what = f"{out} ({len(r.frames)} frames)"
        else:
            paths = rendering.write_frames(r, out)
            what = f"{len(paths)} {'PNG' if r.mode == 'rgb' else 'text'} frames in {out}/"
        rets = ", ".join(f"{x:.2f}" for x in r.returns)
        console.print(f"run {r.run['id']} ({r.run['name']}) at checkpoint step {r.step:,} on {r.env}, from {where}: "
                      f"{len(r.returns)} episode{'s' if len(r.returns) != 1 else ''}, return {rets}; wrote {what}",
                      highlight=False, markup=False, soft_wrap=True)
