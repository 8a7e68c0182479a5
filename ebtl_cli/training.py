"""`ebtl teacher train`, `ebtl transfer`, `ebtl resume`: thin wrappers over ebtl_core.runner."""
from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Optional

import typer

from ebtl_cli.common import (DbOption, DeviceOption, NameOption, SeedOption, SetOption, StepsOption, TrainingBar,
                             UserError, check_device, console, overrides, user_errors)

teacher_app = typer.Typer(help="Train teachers (PPO on a source task, optionally energy-regularised).", no_args_is_help=True)


def _report(summary: dict, store, run_id: int) -> None:
    run = store.get_run(run_id)
    ev = summary.get("last_eval") or {}
    line = f"run {run_id} ({run['name']}) {run['status']}: {summary['steps']:,} steps in {summary['seconds']:.0f} s ({summary['steps_per_s']:,.0f} steps/s)"
    if ev:
        line += f"; final eval return {ev['mean_return']:.3f}"
        if ev.get("success_rate") is not None:
            line += f", success {ev['success_rate']:.0%}"
    console.print(line, highlight=False)


def _train(recipe, store, run_id, teacher, device, resume=False):
    from ebtl_core.runner import Runner
    from ebtl_core.store import default_artifacts_dir
    start = store.get_run(run_id)["current_step"] or 0 if resume else 0
    with TrainingBar(f"run {run_id}", recipe.train.steps, start) as bar:
        runner = Runner(recipe, store, run_id, default_artifacts_dir(store.url), device, teacher, bar.update)
        summary = runner.run(resume=resume)
    _report(summary, store, run_id)


@teacher_app.command("train")
def teacher_train(
    recipe_path: Path = typer.Argument(..., help="teacher recipe (YAML), e.g. recipes/minigrid/alt_goal/teacher.yaml"),
    set_: Optional[list[str]] = SetOption, steps: Optional[int] = StepsOption, seed: Optional[int] = SeedOption,
    name: Optional[str] = NameOption, db: Optional[str] = DbOption, device: str = DeviceOption,
):
    """Train a PPO teacher on its source task and store the run, checkpoints and energy scores."""
    with user_errors():
        from ebtl_core.recipe import load_recipe
        from ebtl_core.runner import create_run
        from ebtl_core.store import Store
        recipe = load_recipe(recipe_path, overrides(set_, steps, seed))
        if recipe.kind != "teacher":
            raise UserError(f"{recipe_path} is a {recipe.kind} recipe; use `ebtl transfer` for it")
        device = check_device(device)
        with Store.open(db) as store:
            run_id = create_run(store, recipe, name=name, recipe_path=str(recipe_path), command=shlex.join(sys.argv), device=device)
            _train(recipe, store, run_id, None, device)


METHOD_HELP = "none | aa (action advising) | finetune | ksrl (kickstarting) | jsrl (JumpStart RL) | ebtl"


def transfer(
    recipe_path: Path = typer.Argument(..., help="transfer recipe (YAML), e.g. recipes/minigrid/alt_goal/transfer.yaml"),
    method: Optional[str] = typer.Option(None, "--method", "-m", help=METHOD_HELP + " (default: the recipe's)"),
    teacher: Optional[str] = typer.Option(None, "--teacher", "-t", help="teacher run id or name (default: the recipe's transfer.teacher)"),
    set_: Optional[list[str]] = SetOption, steps: Optional[int] = StepsOption, seed: Optional[int] = SeedOption,
    name: Optional[str] = NameOption, db: Optional[str] = DbOption, device: str = DeviceOption,
):
    """Train a student on the target task with a transfer method guided by a frozen teacher."""
    with user_errors():
        from ebtl_core.recipe import METHODS, load_recipe
        from ebtl_core.runner import create_run, load_teacher
        from ebtl_core.store import Store
        extra = overrides(set_, steps, seed)
        if method is not None:
            if method not in METHODS:
                raise UserError(f"--method {method!r} is not a method; choose one of: {', '.join(METHODS)}")
            extra.append(f"transfer.method={method}")
        if teacher is not None:
            extra.append(f"transfer.teacher={teacher}")
        recipe = load_recipe(recipe_path, extra)
        if recipe.kind != "transfer":
            raise UserError(f"{recipe_path} is a {recipe.kind} recipe; use `ebtl teacher train` for it")
        device = check_device(device)
        with Store.open(db) as store:
            t = None
            if recipe.transfer.method != "none" or recipe.transfer.teacher is not None:
                if recipe.transfer.teacher is None:
                    raise UserError(f"method {recipe.transfer.method!r} needs a teacher: pass --teacher RUN (see `ebtl list runs --kind teacher`)")
                t = load_teacher(store, recipe.transfer.teacher, recipe.transfer.teacher_step, recipe.env, device)
            run_id = create_run(store, recipe, name=name, recipe_path=str(recipe_path), command=shlex.join(sys.argv), teacher=t, device=device)
            _train(recipe, store, run_id, t, device)


def resume(
    run: str = typer.Argument(..., help="run id or name"),
    db: Optional[str] = DbOption, device: str = DeviceOption,
):
    """Continue an interrupted or failed run from its latest checkpoint (rows after it are discarded)."""
    with user_errors():
        from ebtl_core.runner import load_teacher, stored_recipe
        from ebtl_core.store import Store
        device = check_device(device)
        with Store.open(db) as store:
            info = store.get_run(run)
            if info["status"] == "finished":
                raise UserError(f"run {info['id']} ({info['name']}) is already finished")
            recipe = stored_recipe(info)
            t = None
            if info["teacher_run_id"] is not None:
                t = load_teacher(store, info["teacher_run_id"], recipe.transfer.teacher_step, recipe.env, device)
            _train(recipe, store, info["id"], t, device, resume=True)
