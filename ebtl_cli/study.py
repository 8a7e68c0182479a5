"""`ebtl study run|status`: a study file's grid of runs, resumable, shareable by many processes."""
from __future__ import annotations

import contextlib
import json
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Optional

import typer

from ebtl_cli.common import (DbOption, DeviceOption, UserError, console, db_location, duration, err_console, read_store,
                             user_errors)
from ebtl_cli.listing import Format, print_frame, print_table

study_app = typer.Typer(help="Run experiment grids (studies) and follow them.", no_args_is_help=True)

StudyArg = typer.Argument(..., help="study file (YAML), e.g. studies/alt_goal_main.yaml")


def _load(study_path):
    """The study, read with a progress line on stderr every few seconds while a big grid is validated."""
    from ebtl_core.studies import load_study
    t0 = last = time.monotonic()

    def progress(done: int, total: int) -> None:
        nonlocal last
        now = time.monotonic()
        if now - last >= 2.0 or (done == total and now - t0 >= 2.0):
            last = now
            err_console.print(f"planning: {done:,}/{total:,} runs validated", highlight=False)
    return load_study(study_path, on_progress=progress)


def _plan_line(summary: dict, jobs: int) -> str:
    teachers = f"{summary['teachers']} teacher{'s' if summary['teachers'] != 1 else ''}"
    return (f"{summary['runs']} runs ({teachers}), {summary['env_steps']:,} env steps; "
            f"{summary['finished']} finished, {summary['to_train']} to train ({summary['env_steps_left']:,} env steps, "
            f"about {duration(summary['estimate_s'])} with {jobs} job(s))")


def _estimate_line(summary: dict) -> str | None:
    """How the estimate was made: the fixed costs, the ordering, and where each rate comes from."""
    from ebtl_core.studies import PROCESS_START_S, RUN_START_S
    if not summary["to_train"]:
        return None
    rates = ", ".join(f"{family} {kind} {rate:,.0f} ({'measured' if measured else 'assumed'})"
                      for (family, kind), (rate, measured) in sorted(summary["rates"].items()))
    return (f"  estimate: {PROCESS_START_S:g} s of start-up + {RUN_START_S:g} s per run"
            + (", each teacher before its students" if summary["waits_for_teachers"] else "")
            + f"; env steps/s per job: {rates} (measured: from this database's finished runs; assumed: it has "
              f"none of that kind, docs/studies.md)")


class StudyProgress:
    """One display for the whole study: runs done/total, env steps, the runs in flight, ETA; fed by
    polling the database, so it sees every process working on the study."""

    def __init__(self, study, store):
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
        self.study, self.store = study, store
        self.total_steps = sum(i.steps for i in study.items)
        self.progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                                 TextColumn("{task.fields[runs]}"), TextColumn("{task.completed:>12,.0f}/{task.total:,.0f} steps"),
                                 TimeElapsedColumn(), TimeRemainingColumn(), console=err_console,
                                 disable=not sys.stderr.isatty())
        self.task = self.progress.add_task(study.name, total=self.total_steps, runs="")
        self.plain = not sys.stderr.isatty()
        self.last_plain = 0.0
        self.first: tuple[float, int] | None = None   # (time, env steps) at the first look: the rate is this process's

    def __enter__(self):
        self.progress.__enter__()
        return self

    def __exit__(self, *exc):
        return self.progress.__exit__(*exc)

    def refresh(self) -> None:
        from ebtl_core.studies import status
        rows = status(self.study, self.store)
        done = sum(r["status"] == "finished" for r in rows)
        # a claimed run is 'created' until it has built its env and nets: in flight too (`study status` counts both)
        flying = [r for r in rows if r["status"] in ("created", "running")]
        steps = sum(r["steps"] if r["status"] == "finished" else r["step"] for r in rows)
        runs = f"{done}/{len(rows)} runs finished, {len(flying)} in flight"
        self.progress.update(self.task, completed=steps, runs=runs)
        now = time.time()
        self.first = self.first or (now, steps)
        if self.plain and now - self.last_plain > 30:
            self.last_plain = now
            inflight = ", ".join(f"{r['item']} {r['step']:,}" for r in flying[:4])
            err_console.print(f"{self.study.name}: {runs}; {steps:,}/{self.total_steps:,} env steps"
                              + self._left(now, steps) + (f"; {inflight}" if inflight else ""),
                              highlight=False, soft_wrap=True)

    def _left(self, now: float, steps: int) -> str:
        """``; ~1h05m left at 7,700 env steps/s``: the rate since this process first looked (every
        process on the study counted, a teacher's wait included), once a minute of it has passed."""
        t0, s0 = self.first
        if now - t0 < 60 or steps <= s0:
            return ""
        rate = (steps - s0) / (now - t0)
        return f"; ~{duration((self.total_steps - steps) / rate)} left at {rate:,.0f} env steps/s"


def _event_printer(kind: str, item, reason: str) -> None:
    if kind == "skip":
        console.print(f"skip {item.name}: {reason}", highlight=False)
    elif kind == "start":
        console.print(f"start {item.name} ({reason})", highlight=False)
    elif kind == "failed":
        err_console.print(f"failed {item.name}: {reason}", highlight=False)


@study_app.command("run")
def run(
    study_path: Path = StudyArg,
    jobs: int = typer.Option(1, "--jobs", "-j", min=1, help="runs in parallel on this machine (one process, one torch thread each)"),
    executor: str = typer.Option("local", "--executor", help="local (worker processes here) | ray (one Ray task per run)"),
    address: Optional[str] = typer.Option(None, "--address", help="Ray cluster address (default: a local cluster started for this call)"),
    dry_run: bool = typer.Option(False, "--dry-run", help="print the plan (runs, env steps, time estimate) and start nothing"),
    population: int = typer.Option(1, "--population", "-p", min=1, max=256,
                                   help="train up to P new runs that differ only in their seed together, in one process (each its own run; docs/studies.md)"),
    db: Optional[str] = DbOption, device: str = DeviceOption,
):
    """Train every run of a study that is not finished: finished runs are skipped, unfinished or stale
    ones resumed, changed configurations get new runs. Safe to run in several processes at once."""
    with user_errors():
        from ebtl_core.store import Store, StoreError, resolve_db_url
        from ebtl_core.studies import plan_summary, work
        study = _load(study_path)
        if executor not in ("local", "ray"):
            raise UserError(f"--executor {executor!r}: choose local or ray")
        if executor == "ray" and population > 1:
            raise UserError("--population works with the local executor only (a Ray task trains one run); drop one of them")
        url = resolve_db_url(db)
        if dry_run:  # reads the database if there is one, writes nothing
            from ebtl_core.studies import plan
            try:
                store = Store.open(url, readonly=True)
            except StoreError:
                store = Store.open("sqlite://")   # no database yet: plan against an empty one
            with store:
                rows = plan(study, store, jobs)
                summary = plan_summary(study, store, jobs, rows)
            print_table(["run", "kind", "status", "env steps left", "about", "after"],
                        [(r["item"], r["kind"], r["status"], f"{r['steps_left']:,}",
                          duration(r["seconds"]) if r["seconds"] else "-", r["teacher"] or "")
                         for r in rows], title="planned runs (in training order)")
            _print_plan(study, summary, jobs)
            return
        if executor == "ray":  # refuse a database the cluster cannot share before creating it
            from ebtl_core.ray_executor import check_database
            check_database(url, address)
        with Store.open(url) as store:
            _print_plan(study, plan_summary(study, store, jobs), jobs)
            try:
                done = _execute(study, study_path, url, store, jobs, executor, address, device, population)
            except KeyboardInterrupt:
                err_console.print(f"interrupted: study {study.name} stopped; the runs it was training are marked "
                                  f"interrupted; `ebtl study run {study_path}` continues them", highlight=False)
                raise typer.Exit(130) from None
            rows = plan_summary(study, store, jobs)
        failed = done.get("failed", [])
        console.print(f"study {study.name}: {rows['finished']}/{rows['runs']} runs finished"
                      + (f"; {len(failed)} failed" if failed else ""), highlight=False)
        where = "" if url == resolve_db_url(None) else f" --db {shlex.quote(db_location(store))}"
        console.print(f"  results: {db_location(store)}", highlight=False, soft_wrap=True)
        console.print(f"  next: ebtl report compare --study {shlex.quote(str(study_path))}{where}   (and `ebtl report "
                      f"plot --study {shlex.quote(str(study_path))}{where} --out curves.png`)", highlight=False, soft_wrap=True)
        if failed:
            raise UserError(f"{len(failed)} run(s) failed: {', '.join(failed[:5])}{' ...' if len(failed) > 5 else ''}; "
                            f"`ebtl study status {study_path}` shows why; rerun the study to resume them")


def _print_plan(study, summary: dict, jobs: int) -> None:
    console.print(f"study {study.name}: " + _plan_line(summary, jobs), highlight=False, soft_wrap=True)
    how = _estimate_line(summary)
    if how:
        console.print(how, highlight=False, soft_wrap=True)


def _execute(study, study_path, url, store, jobs, executor, address, device, population: int = 1) -> dict:
    """Run the study with the chosen executor; the outcome names per trained / skipped / failed."""
    from ebtl_core.studies import work
    if executor == "ray":
        from ebtl_core.ray_executor import run_on_ray
        done = run_on_ray(study, url, address, device, on_event=_event_printer)
    elif jobs == 1:
        with _sigterm_as_ctrl_c(), StudyProgress(study, store) as bar:
            def progress_for(item, job):
                return lambda p: bar.refresh() if p.step % (job.recipe.ppo.batch_size * 8) == 0 else None
            done = work(study, store, device, on_event=lambda k, i, r: (_event_printer(k, i, r), bar.refresh()),
                        on_progress_for=progress_for, population=population)
    else:
        with _sigterm_as_ctrl_c():
            done = _run_workers(study, study_path, url, jobs, device, store, population)
    return done


@contextlib.contextmanager
def _sigterm_as_ctrl_c():
    """SIGTERM (a batch scheduler's stop, `kill PID`) stops the study as Ctrl-C does, between runs too,
    with the same message and exit code, instead of killing it silently. In the main thread only."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _stop_when_orphaned(parent: int, poll_s: float = 1.0) -> None:
    """In a worker: once its coordinator ``parent`` is gone (even killed by SIGKILL), send this process
    one SIGTERM, so its run stops at the next update boundary with a checkpoint and nothing trains on
    unwatched. Polled, not Linux's parent-death signal: that one comes once per thread of a dying
    multi-threaded parent, and a second SIGTERM means "stop at once, unsaved"."""
    def watch():
        while os.getppid() == parent:
            time.sleep(poll_s)
        from ebtl_core.runner import set_stop_cause
        set_stop_cause(f"stopped because its study coordinator (pid {parent}) is gone")
        os.kill(os.getpid(), signal.SIGTERM)
    threading.Thread(target=watch, name="orphan-watch", daemon=True).start()


def _run_workers(study, study_path, url, jobs, device, store, population: int = 1) -> dict:
    """Start ``jobs`` `study work` processes and wait for them. Stopping is the coordinator's alone: the
    workers run in their own process group, so a Ctrl-C or a group kill reaches only this process,
    which passes one SIGTERM to each worker (each stops its run at the next update boundary with a
    checkpoint); a second signal passes a second SIGTERM (stop at once). Their output goes to files,
    not pipes, so a chatty worker can never block on a full pipe that nobody reads until the end."""
    import tempfile
    cmd = [sys.executable, "-m", "ebtl_cli.main", "study", "work", str(study_path), "--db", url, "--device", device,
           "--population", str(population), "--parent", str(os.getpid())]
    logs = [(tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")) for _ in range(jobs)]
    procs = []
    try:
        procs = [subprocess.Popen(cmd, stdout=out, stderr=err, text=True, start_new_session=True)
                 for out, err in logs]
        try:
            with StudyProgress(study, store) as bar:
                while any(p.poll() is None for p in procs):
                    bar.refresh()
                    time.sleep(2.0)
                bar.refresh()
        except KeyboardInterrupt:
            _stop_workers(procs)
            raise
        return _outcome(procs, logs)
    finally:
        for p in procs:   # never leave one behind (a failure here, or the wait above cut short)
            if p.poll() is None:
                p.kill()
                p.wait()
        for out, err in logs:
            out.close(); err.close()


def _stop_workers(procs, grace_s: float = 120.0) -> None:
    """One SIGTERM each, then wait for them; another Ctrl-C / SIGTERM meanwhile sends a second (stop at
    once); past ``grace_s`` a worker is killed (its run resumes from its last checkpoint)."""
    for p in procs:
        p.terminate()
    deadline = time.monotonic() + grace_s
    for p in procs:
        while p.poll() is None:
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
            except KeyboardInterrupt:
                for q in procs:
                    if q.poll() is None:
                        q.terminate()


def _outcome(procs, logs) -> dict:
    """The workers' outcomes (each prints one JSON line last); a worker that did not, as a failure."""
    outcome: dict[str, list[str]] = {"trained": [], "skipped": [], "failed": []}
    for p, (out, err) in zip(procs, logs):
        out.seek(0); err.seek(0)
        lines = [line for line in out.read().splitlines() if line.startswith("{")]
        if p.returncode != 0 or not lines:
            last = (err.read().strip().splitlines() or ["(no output)"])[-1]
            outcome["failed"].append(f"worker {p.pid} (exit {p.returncode}: {last})")
            continue
        for k, v in json.loads(lines[-1]).items():
            outcome.setdefault(k, []).extend(v)
    return outcome


@study_app.command("work", hidden=True)
def work_cmd(study_path: Path = StudyArg, db: Optional[str] = DbOption, device: str = DeviceOption,
             population: int = typer.Option(1, "--population", min=1, max=256),
             parent: Optional[int] = typer.Option(None, "--parent", help="stop when this process (the coordinator) is gone")):
    """One worker of `study run --jobs N`: trains what it can claim; prints its outcome as JSON."""
    with user_errors():
        from ebtl_core.store import Store
        from ebtl_core.studies import load_study, work
        study = load_study(study_path)
        if parent is not None:
            _stop_when_orphaned(parent)
        with Store.open(db) as store, _sigterm_as_ctrl_c():
            done = work(study, store, device, population=population)
        typer.echo(json.dumps(done))


@study_app.command("status")
def status_cmd(
    study_path: Path = StudyArg,
    fmt: Format = typer.Option(Format.table, "--format", "-f", help="table | json | csv"),
    db: Optional[str] = DbOption,
):
    """Planned / finished / running / stale / failed counts of a study, and its runs in each."""
    with user_errors():
        from collections import Counter

        from ebtl_core.studies import status
        study = _load(study_path)
        with read_store(db) as store:
            rows = status(study, store)
        if fmt is Format.table:   # without pandas: the common case stays light
            counts = Counter(r["status"] for r in rows)
            order = ["planned", "created", "running", "stale", "interrupted", "failed", "finished"]
            console.print(f"study {study.name}: " + ", ".join(f"{counts[s]} {s}" for s in order if s in counts),
                          highlight=False)
            columns = list(dict.fromkeys(k for r in rows for k in r))
            print_table(columns, [[r.get(c) for c in columns] for r in rows], title="runs")
        else:
            import pandas as pd
            print_frame(pd.DataFrame(rows), fmt)
