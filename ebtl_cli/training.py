"""`ebtl teacher train`, `ebtl transfer`, `ebtl resume`: thin wrappers over ebtl_core.runs."""
from __future__ import annotations

import os
import shlex
from functools import partial
import sys
from pathlib import Path
from typing import Optional

import typer

from ebtl_core.errors import lookup_run
from ebtl_cli.common import (DbOption, DeviceOption, NameOption, SeedOption, SetOption, StepsOption, TrainingBar,
                             UserError, check_device, console, current_run, db_location, err_console, load_cli_recipe,
                             notice, overrides, sqlite_file, user_errors, whole_updates)

from ebtl_cli.tags import NoteStartOption, TagStartOption, checked_note, tag_pairs

teacher_app = typer.Typer(help="Train teachers (PPO on a source task, optionally energy-regularised).", no_args_is_help=True)


def _train(job, hints: bool = True) -> None:
    """Train a prepared job with a progress bar, then print its summary and (``hints``) where its results
    are and what to run next."""
    current_run[:] = [job.run_id]
    run = job.store.get_run(job.run_id)
    total = whole_updates(job.recipe)
    if job.resume:
        err_console.print(f"resuming run {run['id']} ({run['name']}) "
                          + (f"from its checkpoint at step {job.start_step:,} of {total:,}" if job.start_step
                             else f"from step 0 of {total:,} (it has no checkpoint)"), highlight=False, soft_wrap=True)
    with TrainingBar(run["name"], total, job.start_step, job.store, job.run_id) as bar:
        summary = job.run(bar.update, notice)
    _summary_line(job.store, summary, job.recipe)
    if hints:
        _next_steps(job.store, [run])


def _summary_line(store, summary: dict, recipe) -> None:
    """``run 3 (name) finished: 40,192 steps in 14 s (...)``; a resumed run says where it resumed and
    counts the steps it trained now; a budget that is not whole updates says why it ran past it."""
    run = store.get_run(summary["run_id"])
    ev = summary.get("last_eval") or {}
    start, steps = int(summary.get("start_step") or 0), int(summary["steps"])
    done = (f"resumed at step {start:,}, trained {steps - start:,} more steps to {steps:,}" if start
            else f"{steps:,} steps")
    line = (f"run {run['id']} ({run['name']}) {run['status']}: {done} in {summary['seconds']:.0f} s "
            f"({summary['steps_per_s']:,.0f} steps/s)")
    if ev:
        line += f"; final eval return {ev['mean_return']:.3f}"
        if ev.get("success_rate") is not None:
            line += f", success {ev['success_rate']:.0%}"
    console.print(line, highlight=False, soft_wrap=True)
    if steps > recipe.train.budget and steps == whole_updates(recipe):
        console.print(f"  {steps:,}, not {recipe.train.budget:,}: the budget is rounded up to whole updates of "
                      f"ppo.batch_size = {recipe.ppo.batch_size:,} env steps", highlight=False, soft_wrap=True)


def _db_option(store) -> str:
    """`` --db PATH`` for a command line that must reach this database ('' for the default one)."""
    from ebtl_core.store import resolve_db_url
    return "" if store.url == resolve_db_url(None) else f" --db {shlex.quote(db_location(store))}"


def _next_steps(store, runs: list[dict]) -> None:
    """Where the finished runs' results are, and the command to run next: a transfer from a teacher,
    a comparison for a student."""
    runs = [store.get_run(r["id"]) for r in runs]
    if any(r["status"] != "finished" for r in runs):
        return
    names = " ".join(shlex.quote(r["name"]) for r in runs)
    db = _db_option(store)
    console.print(f"  results: {db_location(store)} (`ebtl show run {shlex.quote(runs[0]['name'])}{db}`)",
                  highlight=False, soft_wrap=True)
    first = runs[0]
    if first["kind"] == "teacher":
        from ebtl_core.shipped import transfers_for
        found = transfers_for(first["env"], first.get("recipe_path"))
        recipe = found[0] if found else "TRANSFER_RECIPE"
        console.print(f"  next: ebtl transfer {recipe} --teacher {shlex.quote(first['name'])}{db}"
                      + ("" if found else "   (a transfer recipe for its task; `ebtl recipes list`)"),
                      highlight=False, soft_wrap=True)
    else:
        console.print(f"  next: ebtl report compare --env {first['env']}{db}   (or `ebtl report plot --run "
                      f"{names}{db}`)", highlight=False, soft_wrap=True)


def _train_population(job) -> None:
    """Train a population job with one progress bar (aggregate steps/s), then one line per member."""
    ids = job.run_ids
    # the Ctrl-C line then says `ebtl resume <all the ids>`: the command that resumes the population
    current_run[:] = [" ".join(map(str, ids))]
    first = job.jobs[0]
    if first.resume:
        err_console.print(f"resuming runs {', '.join(map(str, ids))} as one population from their checkpoints at "
                          f"step {job.start_step:,}", highlight=False, soft_wrap=True)
    total = whole_updates(first.recipe)
    names = [job.store.get_run(i)["name"] for i in ids]
    with TrainingBar(f"{names[0]} .. {names[-1]} ({len(ids)} seeds)", total, job.start_step) as bar:
        summaries = job.run(bar.update, notice)
    for summary in summaries:
        _summary_line(job.store, summary, first.recipe)
    _next_steps(job.store, [{"id": i} for i in ids])


def _start(job) -> None:
    from ebtl_core.runs import PopulationJob
    if isinstance(job, PopulationJob):
        _train_population(job)
    else:
        _train(job)


PopulationOption = typer.Option(None, "--population", min=1, max=256,
                                help="train P seeds (seed, seed+1, ...) in one process, their network work batched; "
                                     "each is its own run (sets train.population)")


@teacher_app.command("train")
def teacher_train(
    recipe_path: Path = typer.Argument(..., help="teacher recipe (YAML), e.g. recipes/minigrid/alt_goal/teacher.yaml"),
    set_: Optional[list[str]] = SetOption, steps: Optional[int] = StepsOption, seed: Optional[int] = SeedOption,
    name: Optional[str] = NameOption, db: Optional[str] = DbOption, device: str = DeviceOption,
    population: Optional[int] = PopulationOption,
    note: Optional[str] = NoteStartOption, tags: Optional[list[str]] = TagStartOption,
):
    """Train a PPO teacher on its source task and store the run, checkpoints and energy scores."""
    with user_errors():
        from ebtl_core import runs
        from ebtl_core.store import Store
        meta = dict(note=checked_note(note), tags=tag_pairs(tags))   # checked before any database is made
        extra = overrides(set_, steps, seed)
        if population is not None:
            extra.append(f"train.population={population}")
        recipe = load_cli_recipe(recipe_path, set_, steps, extra)
        device = check_device(device)
        runs.check_kind(recipe, "teacher", str(recipe_path))   # before the database is made
        with Store.open(db) as store:
            make = partial(runs.new_population, kind="teacher") if recipe.train.population > 1 else runs.new_teacher
            _start(make(store, recipe, name=name, recipe_path=str(recipe_path), command=shlex.join(sys.argv), device=device,
                        **meta))


def _list_methods(value: bool) -> None:
    """``--list-methods``: eager, so it needs no RECIPE (as `--help` needs none)."""
    if value:
        with user_errors():  # a plugin that cannot be imported (EBTL_PLUGINS) is one line
            from ebtl_core.methods import methods
            for n, c in methods().items():
                console.print(f"{n:10s} {c.help}", highlight=False)
        raise typer.Exit()


def transfer(
    recipe_path: Path = typer.Argument(..., help="transfer recipe (YAML), e.g. recipes/minigrid/alt_goal/transfer.yaml"),
    method: Optional[str] = typer.Option(None, "--method", "-m", help="transfer method (default: the recipe's); see `ebtl transfer --list-methods`"),
    teacher: Optional[str] = typer.Option(None, "--teacher", "-t", help="teacher run id or name (default: the recipe's transfer.teacher)"),
    set_: Optional[list[str]] = SetOption, steps: Optional[int] = StepsOption, seed: Optional[int] = SeedOption,
    name: Optional[str] = NameOption, db: Optional[str] = DbOption, device: str = DeviceOption,
    allow_teacher_mismatch: bool = typer.Option(False, "--allow-teacher-mismatch", help="use a teacher whose source task is not one the recipe's transfer.teacher_envs names"),
    list_methods: bool = typer.Option(False, "--list-methods", callback=_list_methods, is_eager=True,
                                      help="list the transfer methods and exit (no RECIPE needed)"),
    population: Optional[int] = PopulationOption,
    note: Optional[str] = NoteStartOption, tags: Optional[list[str]] = TagStartOption,
):
    """Train a student on the target task with a transfer method guided by a frozen teacher."""
    with user_errors():
        from ebtl_core import runs
        from ebtl_core.methods import methods
        from ebtl_core.errors import did_you_mean
        from ebtl_core.store import Store, resolve_db_url
        meta = dict(note=checked_note(note), tags=tag_pairs(tags))   # checked before any database is made
        extra = overrides(set_, steps, seed)
        if method is not None:
            if method not in methods():
                raise UserError(f"--method {method!r} is not a method{did_you_mean(method, methods())}; "
                                f"choose one of: {', '.join(methods())}")
            extra.append(f"transfer.method={method}")
        if teacher is not None:
            extra.append(f"transfer.teacher={teacher}")
        if population is not None:
            extra.append(f"train.population={population}")
        recipe = load_cli_recipe(recipe_path, set_, steps, extra)
        device = check_device(device)
        runs.check_transfer(recipe, str(recipe_path))
        url = resolve_db_url(db)
        file = sqlite_file(url)
        if recipe.transfer.teacher is not None and file is not None and not file.exists():
            # no database, so no teacher in it: say so without creating the file
            raise UserError(f"no teacher run '{recipe.transfer.teacher}': there is no database at {file} yet; "
                            f"train a teacher there first (`ebtl teacher train RECIPE`) or pass --db")
        with Store.open(url) as store:
            make = partial(runs.new_population, kind="transfer") if recipe.train.population > 1 else runs.new_transfer
            _start(make(store, recipe, name=name, recipe_path=str(recipe_path), command=shlex.join(sys.argv),
                        device=device, allow_teacher_mismatch=allow_teacher_mismatch, **meta))


def resume(
    run: list[str] = typer.Argument(..., help="run id or name; several: resumed as one population when they are one "
                                                "recipe but for the seed at the same checkpoint step, else one by one"),
    stop_at: Optional[int] = typer.Option(None, "--stop-at", min=1, help="continue a finished prefix run "
                                          "(train.stop_at) to this env step, at most its train.steps (the same run, its "
                                          "schedules unchanged); or stop an unfinished one there"),
    db: Optional[str] = DbOption, device: str = DeviceOption,
):
    """Continue an interrupted, failed or stale run from its newest intact checkpoint (rows after it are
    discarded); with --stop-at, also a finished prefix run."""
    with user_errors():
        from ebtl_core import runs
        from ebtl_core.store import Store
        device = check_device(device)
        with Store.open(db) as store:
            if len(run) == 1 or stop_at is not None:
                for ref in run:
                    _train(runs.resume(store, ref, device, stop_at=stop_at))
                return
            population, one_by_one, why = runs.resume_many(store, run, device)
            if why is not None:
                notice(why)
            if population is not None:
                _train_population(population)
            for run_id in one_by_one:
                _train(runs.resume(store, run_id, device))


def reproduce(
    run: str = typer.Argument(..., help="a finished run's id or name"),
    db: Optional[str] = DbOption,
    into: Optional[str] = typer.Option(None, "--into", help="database to retrain into (SQLAlchemy URL or SQLite path; "
                                                            "default: a scratch SQLite file, removed afterwards)"),
    device: str = DeviceOption,
):
    """Train a finished run again from the recipe it recorded (its teacher first) and compare every recorded
    row. Where the stored runs trained on this platform (CPU, kernel ISA, library versions, threads), bit
    identity is expected: exit 0 when all rows are identical, 1 when any differs. On another platform it
    reports how far the two agree (first differing action, AUC beside the seed-to-seed spread) and exits 1
    only if the runs do not even record the same rows."""
    import tempfile
    from unittest import mock
    with user_errors():
        from ebtl_core.reproduce import agreement, compare, expectation, retrain
        from ebtl_core.store import Store
        from ebtl_cli.listing import print_table
        device = check_device(device)
        with Store.open(db) as source, tempfile.TemporaryDirectory(prefix="ebtl-reproduce-") as scratch:
            run_id = lookup_run(source, run)["id"]  # a bad reference fails before anything is made
            expect = expectation(source, run_id, device)
            if expect.bit_identical:
                notice("same platform as every stored segment: expecting bit-identical rows")
            else:
                notice("another platform than the stored run's: expecting last-bit differences, so agreement is "
                       "reported instead of bit identity")
                for reason in expect.reasons:
                    notice(f"  {reason}")
                if expect.hint:
                    notice(expect.hint)
            url = into or f"sqlite:///{Path(scratch) / 'reproduce.db'}"
            # a scratch database keeps its checkpoints in the scratch directory too (removed with it)
            artifacts = {"EBTL_ARTIFACTS": str(Path(scratch) / "artifacts")} if into is None else {}
            with mock.patch.dict(os.environ, artifacts), Store.open(url) as target:
                trained = retrain(source, target, run_id, device, partial(_train, hints=False), notice)
                rows = [c for src, dst in trained.items() for c in compare(source, src, target, dst)]
                agree = [] if expect.bit_identical else [agreement(source, src, target, dst) for src, dst in trained.items()]
        print_table(["run", "table", "rows", "rerun rows", "same", "detail"],
                    [(c.run, c.table, c.rows, c.rerun_rows, "yes" if c.same else "NO", c.detail) for c in rows])
        bad = [c for c in rows if not c.same]
        for c in rows:
            if c.stops:   # the results are compared without it; the schedule is said apart
                notice(f"{c.run}: its schedule had an extra stop checkpoint at step "
                       f"{', '.join(f'{s:,}' for s in c.stops)}: it was stopped (Ctrl-C / SIGTERM) and resumed there; "
                       f"a stop changes no result, so it is not compared")
        if bad and agree:
            for a in agree:
                console.print(f"{a.run}: {a.line()}", highlight=False, markup=False, soft_wrap=True)
            if not all(a.structure_same for a in agree):
                console.print("differs beyond platform noise: the rerun did not record the same rows (steps, "
                              "evaluations or checkpoints)", highlight=False)
                raise typer.Exit(1)
            console.print(f"agrees as far as another platform allows: {len(bad)} of {len(rows)} tables differ in "
                          f"values, none in structure", highlight=False)
            return
        if bad:
            console.print(f"differs: {len(bad)} of {len(rows)} tables are not identical", highlight=False)
            raise typer.Exit(1)
        console.print(f"reproduced: all {len(rows)} tables of {len(trained)} run(s) are identical", highlight=False)
