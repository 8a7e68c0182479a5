"""Shared CLI plumbing: options, the one-line error contract, the progress bar."""
from __future__ import annotations

import contextlib
import sys
import warnings
from pathlib import Path
from typing import Iterator, Optional

import typer


class LazyConsole:
    """A rich ``Console`` made on first use (importing rich costs every command ~40 ms, and most
    read-only commands print plain text): any attribute is the real console's. ``real`` is the console
    itself, for code that wants a true ``Console`` instance."""

    def __init__(self, **kwargs):
        self._kwargs, self._console = kwargs, None

    @property
    def real(self):
        if self._console is None:
            from rich.console import Console

            self._console = Console(**self._kwargs)
        return self._console

    def __getattr__(self, name: str):
        return getattr(self.real, name)

    # special methods are looked up on the type, not through __getattr__
    def __enter__(self):
        return self.real.__enter__()

    def __exit__(self, *exc):
        return self.real.__exit__(*exc)


# piped output keeps whole rows (rich would wrap at 80 columns); decided at import, as before
err_console = LazyConsole(stderr=True)
console = LazyConsole(width=None if sys.stdout.isatty() else 200)

#: the largest --steps and --seed (kept in step with ebtl_core.recipe.MAX_STEPS and SEED_LIMIT, not imported:
#: the CLI starts without pydantic)
MAX_STEPS_OPTION = 1 << 62
MAX_SEED_OPTION = (1 << 32) - 1
DbOption = typer.Option(None, "--db", help="results database: SQLAlchemy URL or SQLite file path (env: EBTL_DB; default: ./ebtl.db)")
SetOption = typer.Option(None, "--set", "-s", help="override a recipe value, e.g. --set ppo.lr=0.001 (repeatable)")
#: ``--steps N`` alone keeps at least this many evaluations after the first one (``load_cli_recipe``)
MIN_EVALUATIONS = 10
StepsOption = typer.Option(None, "--steps", min=1, max=MAX_STEPS_OPTION, help=f"training budget in env steps (overrides train.steps); also caps "
                           f"train.eval_every at N/{MIN_EVALUATIONS} (not below ppo.batch_size), so a short run "
                           f"still has ~{MIN_EVALUATIONS} evaluations, unless --set train.eval_every=... is given")
SeedOption = typer.Option(None, "--seed", min=0, max=MAX_SEED_OPTION, help="seed (overrides the recipe's seed), below 2**32")
NameOption = typer.Option(None, "--name", help="run name (default: recipe name, method and seed, made unique)")
DeviceOption = typer.Option("cpu", "--device", help="torch device: cpu, or cuda where a GPU exists")


class UserError(Exception):
    """A mistake the user can fix; printed as one line."""


@contextlib.contextmanager
def user_errors() -> Iterator[None]:
    """Turn every known user mistake into `error: ...` on stderr and exit code 1 (never a traceback)."""
    from ebtl_core.errors import EbtlWarning, RecipeError, RunError
    from ebtl_core.store import StoreError
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always", DeprecationWarning)
            warnings.simplefilter("always", EbtlWarning)
            warnings.showwarning = _one_line_warning
            yield
    except (UserError, RecipeError, RunError, StoreError) as exc:
        message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        from rich.markup import escape  # a message may hold [brackets] (file names, 'ebtl[parquet]')
        err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
        raise typer.Exit(1) from None
    except KeyboardInterrupt:
        ids = str(current_run[0]).split() if current_run else []
        what = (f"run {ids[0]} is" if len(ids) == 1 else f"runs {', '.join(ids)} are") if ids else "the run is"
        resume = f"ebtl resume {' '.join(ids)}" if ids else "ebtl resume RUN"
        err_console.print(f"interrupted: {what} marked 'interrupted'; continue with `{resume}`", highlight=False)
        raise typer.Exit(130) from None


def check_method_filter(method: Optional[str], db: Optional[str]) -> None:
    """A ``--method`` filter of a listing: a registered method (the built-ins, plugins imported), or one
    that runs in the database used (a plugin not imported here); anything else is one line with the
    closest names, as --kind and --status are. Imports no torch."""
    if method is None:
        return
    from ebtl_core.methods.registry import _REGISTRY, BUILTIN
    known = [*BUILTIN, *(n for n in _REGISTRY if n not in BUILTIN)]
    if method in known:
        return
    from ebtl_core.errors import did_you_mean
    from ebtl_core.store import Store
    with Store.open(db, readonly=True) as store:
        used = [str(m) for m in store.list_runs(kind="transfer", columns=["method"])["method"].dropna().unique()]
    if method in used:
        return
    known += [m for m in used if m not in known]
    raise UserError(f"--method {method!r} is not a method{did_you_mean(method, known)}; choose one of: {', '.join(known)}")


def duration(seconds: float) -> str:
    """``1h05m`` / ``4m09s``: for plans and progress lines."""
    seconds = int(seconds)
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m" if seconds >= 3600 else f"{seconds // 60}m{seconds % 60:02d}s"


def read_store(db: Optional[str]):
    """The database opened read-only for a listing or report command, its schema note (a database
    older than this ebtl, read as far as it goes) printed on stderr."""
    from ebtl_core.store import Store
    store = Store.open(db, readonly=True)
    if store.schema_note:
        err_console.print(f"note: {store.schema_note}", highlight=False, soft_wrap=True)
    return store


def db_location(store) -> str:
    """A database for people: a SQLite file's path, else its URL (password masked)."""
    from ebtl_core.errors import database_location
    return database_location(store)


def sqlite_file(url: str) -> Optional[Path]:
    """The file of a ``sqlite:///PATH`` URL (None for in-memory SQLite and other databases)."""
    rest = url.removeprefix("sqlite:///") if url.startswith("sqlite:///") else None
    if not rest or rest.startswith(":memory:") or rest.startswith("file:"):
        return None
    return Path(rest.split("?", 1)[0])


def _file_kind(mode: int) -> str:
    import stat
    for test, name in ((stat.S_ISLNK, "a symbolic link"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISDIR, "a directory")):
        if test(mode):
            return name
    return "not a regular file"


def _mode_of(out: Path, option: str) -> int | None:
    """``out``'s file mode, not following a symbolic link; None when nothing is there."""
    import os
    try:
        return os.lstat(out).st_mode
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise UserError(f"{option} {out}: {exc.strerror or exc}") from None


def check_out_file(out: Path, option: str = "--out") -> None:
    """An output file a command will write or replace: fine when it does not exist or is a regular file;
    anything else (a directory, a FIFO, a device, a socket, a symbolic link) is refused in one line, so
    no write ever replaces or feeds what is not a plain file."""
    import stat
    mode = _mode_of(out, option)
    if mode is None:
        return
    if stat.S_ISDIR(mode):
        raise UserError(f"{option} {out} is a directory; give a file name")
    if not stat.S_ISREG(mode):
        raise UserError(f"{option} {out} is {_file_kind(mode)}, not a regular file; ebtl writes or replaces regular "
                        f"files only: give another file name")


#: what `report paper` writes into its --out directory; a directory holding anything else is not replaced
REPORT_MARKER = ".ebtl-report"
REPORT_ENTRIES = {"index.html", "report.md", "figures", REPORT_MARKER}


def check_out_dir(out: Path, option: str = "--out", replace: bool = False) -> None:
    """An output directory: refused when it exists and is not a directory (a file, a FIFO, ...). With
    ``replace`` (the whole directory is swapped for a new one) it must also be empty or hold only what a
    report writes (index.html, report.md, figures/), so that nothing else in it can be lost."""
    import os
    import stat
    mode = _mode_of(out, option)
    if mode is None:
        return
    if not stat.S_ISDIR(mode):
        raise UserError(f"{option} {out} is {'a file' if stat.S_ISREG(mode) else _file_kind(mode)}, not a directory; "
                        f"give a directory name (it is made if missing)")
    if replace:
        others = sorted(set(os.listdir(out)) - REPORT_ENTRIES)
        if others:
            raise UserError(f"{option} {out} holds files a report does not write (e.g. {others[0]!r}), and the report "
                            f"replaces the whole directory; give a new or empty directory")


def no_space(exc: BaseException) -> bool:
    import errno
    return isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT)


@contextlib.contextmanager
def replaced_dir(out: Path) -> Iterator[Path]:
    """Build a directory in a temporary one next to ``out`` (yielded), then swap it in for ``out``:
    readers see the old directory or the new one, never a mix. On any failure (Ctrl-C, a full disk)
    the temporary directory is removed and ``out`` is left as it was; a full disk is one UserError line.
    The old directory is renamed aside and removed after the new one is in place (a kill between the
    two renames leaves it as ``.NAME.old-*`` beside ``out``)."""
    import os
    import shutil
    import tempfile
    out = Path(out)
    check_out_dir(out, replace=True)
    parent = out.absolute().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=parent, prefix=f".{out.name}.new-"))
    except OSError as exc:
        raise UserError(f"cannot write {out}: {exc.strerror or exc}") from None
    try:
        yield tmp
        (tmp / REPORT_MARKER).write_text("written by `ebtl report paper`; the directory is replaced as a whole\n")
        os.chmod(tmp, 0o777 & ~_umask())   # mkdtemp makes it 0700
        check_out_dir(out, replace=True)   # someone may have put files there meanwhile
        old = None
        if out.exists():
            old = Path(tempfile.mkdtemp(dir=parent, prefix=f".{out.name}.old-"))
            os.replace(out, old / out.name)
        os.replace(tmp, out)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if no_space(exc):
            raise UserError(f"no space left on the device while writing {out}: {out} is unchanged; free some "
                            f"space and run it again") from None
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _umask() -> int:
    import os
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: the run a training command is working on (named by the Ctrl-C message)
current_run: list = []


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    from rich.markup import escape
    err_console.print(f"[yellow]warning:[/] {escape(str(message))}", highlight=False, soft_wrap=True)


def notice(text: str) -> None:
    """A one-line note on stderr (e.g. a damaged checkpoint skipped on resume)."""
    err_console.print(f"note: {text}", highlight=False, soft_wrap=True)


def overrides(values: Optional[list[str]], steps: Optional[int], seed: Optional[int]) -> list[str]:
    out = list(values or [])
    if steps is not None:
        out.append(f"train.steps={steps}")
    if seed is not None:
        out.append(f"seed={seed}")
    return out


def load_cli_recipe(recipe_path, set_: Optional[list[str]], steps: Optional[int], extra: list[str]):
    """The recipe of a training command: ``extra`` (the --set, --steps, --seed ... overrides) applied,
    and with ``--steps N`` but no ``--set train.eval_every``, ``train.eval_every`` capped at
    ``max(ppo.batch_size, N // MIN_EVALUATIONS)`` (a recipe made for 200K steps evaluates every 10K:
    at --steps 20000 that would be two points of a curve). The cap is an override like any other, so
    it is part of the run's resolved recipe (its identity)."""
    from ebtl_core.recipe import load_recipe
    recipe = load_recipe(recipe_path, extra)
    explicit = any(s.split("=", 1)[0].strip() == "train.eval_every" for s in set_ or [])
    if steps is not None and not explicit:
        cap = max(recipe.ppo.batch_size, steps // MIN_EVALUATIONS)
        if recipe.train.eval_every > cap:
            recipe = load_recipe(recipe_path, [*extra, f"train.eval_every={cap}"])
    return recipe


def check_device(device: str) -> str:
    import torch
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError(f"--device {device}: no CUDA GPU is available here; use --device cpu")
    if not (device == "cpu" or device.startswith("cuda")):
        raise UserError(f"--device {device!r} is not supported; use cpu or cuda")
    return device


def whole_updates(recipe) -> int:
    """The step a run of ``recipe`` ends at: its budget ``train.steps`` rounded up to whole updates of
    ``ppo.batch_size`` env steps (the loop updates until the budget is reached, never part of a batch)."""
    batch = recipe.ppo.batch_size
    return -(-recipe.train.budget // batch) * batch


class TrainingBar:
    """A rich progress bar fed by the runner's progress callback; on a pipe or log, one line per
    evaluation instead. With ``store`` and ``run_id`` of a student with a teacher it also shows the
    guided fraction of the latest update (the run's ``guided_fraction`` metric) and its tau."""

    REFRESH_S = 2.0   # how often the guidance figures are read back from the store

    def __init__(self, description: str, total: int, start: int = 0, store=None, run_id: int | None = None):
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self.progress = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(),
            TextColumn("{task.completed:>9,.0f}/{task.total:,.0f} steps"),
            TextColumn("{task.fields[rate]:>6.0f} steps/s"),
            TextColumn("return {task.fields[ret]}"), TextColumn("eval {task.fields[eval]}"),
            TextColumn("{task.fields[guide]}"),
            TextColumn("elapsed"), TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(),
            console=err_console.real, disable=not sys.stderr.isatty(), transient=False,
        )
        self.task = self.progress.add_task(description, total=total, completed=start, rate=0.0, ret="-", eval="-", guide="")
        self.description, self.total = description, total
        self.plain = not sys.stderr.isatty()   # logs and pipes get one line per evaluation instead of a bar
        self.last_logged = None
        self.store, self.run_id = store, run_id
        guided = False
        if store is not None and run_id is not None:
            run = store.get_run(run_id)
            guided = run["kind"] == "transfer" and run["teacher_run_id"] is not None
        self.guided, self.tau, self.guide, self.read_at = guided, None, "", 0.0

    def __enter__(self):
        self.progress.__enter__()
        return self

    def __exit__(self, *exc):
        return self.progress.__exit__(*exc)

    def _guidance(self, force: bool) -> str:
        """``guided 12% tau 3.41``: the latest update's guided fraction and the run's tau (read back at
        most every REFRESH_S seconds; tau is a run field the run sets as it starts)."""
        import math
        import time
        if not self.guided or (not force and time.monotonic() - self.read_at < self.REFRESH_S):
            return self.guide
        self.read_at = time.monotonic()
        if self.tau is None:
            self.tau = self.store.get_run(self.run_id).get("tau")
        g = self.store.metrics(self.run_id, "guided_fraction")
        text = f"guided {g['value'].iloc[-1]:.0%}" if not g.empty else ""
        if self.tau is not None and math.isfinite(self.tau):
            text += f" tau {self.tau:.3g}"
        self.guide = text.strip()
        return self.guide

    def update(self, p) -> None:
        ev = "-"
        if p.last_eval is not None:
            ev = f"{p.last_eval['mean_return']:.2f}"
            if p.last_eval.get("success_rate") is not None:
                ev += f" ({p.last_eval['success_rate']:.0%})"
        ret = f"{p.recent_return:.2f}" if p.recent_return is not None else "-"
        log = self.plain and p.last_eval is not None and p.last_eval is not self.last_logged
        guide = self._guidance(force=log)
        self.progress.update(self.task, completed=p.step, rate=p.steps_per_s, ret=ret, eval=ev, guide=guide)
        if log:
            self.last_logged = p.last_eval
            task = self.progress.tasks[0]
            timing = f"elapsed {duration(task.elapsed or 0)}"
            if task.time_remaining is not None:
                timing += f", about {duration(task.time_remaining)} left"
            err_console.print(f"{self.description}: step {p.step:,}/{self.total:,}  {p.steps_per_s:,.0f} steps/s  "
                              f"return {ret}  eval {ev}" + (f"  {guide}" if guide else "") + f"  {timing}",
                              highlight=False, soft_wrap=True)
