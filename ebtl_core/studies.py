"""Studies: the paper's experiment grids as one resumable plan of runs.

A study file names a recipe, optionally a teacher (a recipe trained first, once, or an existing run),
overrides applied to every run (``set``) and ``grids``, a union of cartesian products over any recipe
keys (``teacher.<key>`` varies the teacher's recipe; ``seed`` the seed; an axis whose values are
mappings sets several keys at once)::

    name: alt-goal-grid
    recipe: ../recipes/minigrid/alt_goal/transfer.yaml      # relative to the study file
    teacher: {recipe: ../recipes/minigrid/alt_goal/teacher.yaml, seed: 0}
    set: {train.eval_every: 10000}
    grids:
      - {transfer.method: [none, aa], seed: [0, 1, 2]}
      - {transfer.method: [ebtl], transfer.ebtl.q: [0.1, 0.5], seed: [0, 1, 2]}

Run identity is the resolved configuration: a planned run is an existing run only if its resolved
recipe hash matches (a transfer's recipe holds its teacher run, so the teacher is part of it).
Rerunning skips finished runs, resumes unfinished or stale ones and creates runs for changed
configurations; names are for people (``alt-goal-grid/ebtl-q0.5-s1``, with ``#<hash>`` appended
when that name already belongs to another configuration). Any number of processes may work on one
study: each run is claimed in one compare-and-swap transaction (``Store.claim_run``) or created
under its unique name, so none is trained twice.
"""
from __future__ import annotations

import collections
import contextlib
import itertools
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from ebtl_core import shipped
from ebtl_core.errors import RecipeError, RunError, did_you_mean, lookup_run
from ebtl_core.recipe import SEED_LIMIT, Recipe, load_recipe, read_yaml_file, resolved
from ebtl_core.store import StoreError

#: short names of common axes in run names (others: the key's last segment)
ABBREV = {"transfer.method": "", "seed": "s", "transfer.ebtl.q": "q", "transfer.ebtl.decay_fraction": "d",
          "transfer.aa.decay_fraction": "d", "teacher.seed": "ts"}
#: env steps per second per process when the database has no finished run of the kind to measure
FALLBACK_STEPS_PER_S = {"minigrid": 3500.0, "overcooked": 3500.0}
#: the plan's fixed costs, measured on a 2-core machine (docs/studies.md, "Time estimates"): a `study
#: run` process's start (importing torch, reading and validating the study, planning), and each run's
#: own (building its env and nets, loading its teacher, its first evaluation, its final checkpoint and
#: a teacher's energy scoring), which do not shrink with its budget
PROCESS_START_S = 8.0
RUN_START_S = 1.5
#: the most runs one study file may plan (docs/studies.md, "Limits"); env EBTL_MAX_STUDY_RUNS raises it.
#: Each planned run is validated as the study is read (~1 ms each) and listed by --dry-run
MAX_STUDY_RUNS = 2_000


def max_study_runs() -> int:
    """``EBTL_MAX_STUDY_RUNS`` (a positive integer), else MAX_STUDY_RUNS."""
    import os
    text = os.environ.get("EBTL_MAX_STUDY_RUNS", "").strip()
    if not text:
        return MAX_STUDY_RUNS
    if not text.isdigit() or int(text) < 1:
        raise RecipeError(f"EBTL_MAX_STUDY_RUNS={text!r} is not a positive whole number (default {MAX_STUDY_RUNS:,})")
    return int(text)


class TeacherSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    recipe: str = Field(description="teacher recipe, relative to the study file")
    seed: int | None = Field(None, ge=0, lt=SEED_LIMIT, description="the teacher's seed (default: the recipe's)")
    set: dict[str, Any] = Field(default_factory=dict, description="overrides of the teacher recipe")


class StudyFile(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(min_length=1, max_length=80, description="the study's name: the prefix of its runs' names")
    recipe: str = Field(description="the recipe every run starts from, relative to the study file")
    teacher: TeacherSpec | str | int | None = Field(None, description="a teacher recipe to train once, or a run id/name")
    set: dict[str, Any] = Field(default_factory=dict, description="overrides applied to every run")
    grids: list[dict[str, list]] = Field(default_factory=lambda: [{}], description="a union of cartesian products")

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if v != v.strip() or "/" in v or "#" in v:
            raise ValueError("must have no surrounding spaces, '/' or '#'")
        return v

    @field_validator("grids")
    @classmethod
    def _grids(cls, v):
        if not v:
            raise ValueError("is empty, so the study plans no runs; give at least one grid, or leave grids out "
                             "for one run of the recipe")
        for i, grid in enumerate(v):
            for key, values in grid.items():
                if not values:
                    raise ValueError(f"grid {i + 1}: axis {key!r} has no values")
        return v


@dataclass
class Item:
    """One planned run."""

    name: str
    kind: str                       # teacher | transfer
    recipe_path: Path
    overrides: list[str]
    axes: dict[str, Any]
    teacher: "Item | str | None" = None  # a planned teacher, an existing run ref, or none
    steps: int = 0
    family: str = "minigrid"
    _resolved: dict = field(default_factory=dict, repr=False)
    _hashes: dict = field(default_factory=dict, repr=False)

    def resolve(self, teacher_run_id: int | None = None) -> Recipe:
        """The item's resolved recipe (a student's with its teacher run), validated once."""
        if teacher_run_id not in self._resolved:
            extra = list(self.overrides)
            if self.kind == "transfer" and teacher_run_id is not None:
                extra.append(f"transfer.teacher={teacher_run_id}")
            self._resolved[teacher_run_id] = load_recipe(self.recipe_path, extra)
        return self._resolved[teacher_run_id]

    def recipe_hash(self, teacher_run_id: int | None = None) -> str:
        """``resolve(teacher_run_id).hash()``, computed once: a study's progress display looks every
        item up every few seconds, and the hash (a YAML dump) cost ~0.1 s per item. A student's recipe
        with its teacher run is the one validated without it, ``transfer.teacher`` set (what the
        override would validate to): no second read and validation of its files (``study status``)."""
        if teacher_run_id not in self._hashes:
            if teacher_run_id is None or teacher_run_id in self._resolved or self.kind != "transfer":
                recipe = self.resolve(teacher_run_id)
            else:
                base = self.resolve(None)
                recipe = base.model_copy(update={"transfer": base.transfer.model_copy(
                    update={"teacher": str(int(teacher_run_id))})})
            self._hashes[teacher_run_id] = recipe.hash()
        return self._hashes[teacher_run_id]


@dataclass
class Study:
    name: str
    path: Path
    items: list[Item]                           # teachers first
    teachers: list[Item] = field(default_factory=list)

    def by_name(self) -> dict[str, Item]:
        return {i.name: i for i in self.items}


def _overrides(mapping: dict[str, Any]) -> list[str]:
    return [f"{k}={yaml.safe_dump(v, default_flow_style=True).strip().removesuffix('...').strip()}"
            for k, v in mapping.items()]


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def _label(axes: dict[str, Any]) -> str:
    parts = []
    for key, value in axes.items():
        if isinstance(value, dict):  # an axis of override sets: each key's last segment and value
            parts.extend(f"{k.split('.')[-1]}{_fmt(v)}" for k, v in value.items())
        else:
            parts.append(f"{ABBREV.get(key, key.split('.')[-1])}{_fmt(value)}")
    # paired keys with one value (model.arch + teacher.model.arch) say it once
    return "-".join(dict.fromkeys(parts)) or "run"


def _expand(grid: dict[str, list]) -> list[dict[str, Any]]:
    keys = list(grid)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]


def _flatten_axes(axes: dict[str, Any]) -> dict[str, Any]:
    """Axis values as dotted overrides (a mapping-valued axis contributes all its keys)."""
    out: dict[str, Any] = {}
    for key, value in axes.items():
        out.update(value if isinstance(value, dict) else {key: value})
    return out


def load_study(path: str | Path, on_progress: Callable[[int, int], None] | None = None) -> Study:
    """Read, validate and expand a study file (or a shipped study by name, ``alt_goal_main``;
    ``ebtl_core.shipped``); every planned recipe is validated now (one line on error). A study that
    would plan more than ``max_study_runs()`` runs is refused before any is expanded.
    ``on_progress(done, total)`` is told after each planned run is validated."""
    path = shipped.resolve(path, "study")
    if not path.is_file():
        raise RecipeError(f"study file not found: {path}")
    data = read_yaml_file(path, "study")
    try:
        spec = StudyFile.model_validate(data or {})
    except ValidationError as exc:
        err = exc.errors()[0]
        parts = [str(p) for p in err["loc"] if p not in ("TeacherSpec", "str", "int")]   # union members' tags
        loc = ".".join(parts)
        hint = ""
        if err["type"] == "extra_forbidden":
            fields = StudyFile.model_fields if len(parts) == 1 else TeacherSpec.model_fields if parts[0] == "teacher" else {}
            hint = did_you_mean(parts[-1], fields, n=1)
        raise RecipeError(f"{path}: '{loc}': {err['msg'].removeprefix('Value error, ')}{hint}") from None
    cells = [math.prod(len(values) for values in grid.values()) for grid in spec.grids]
    limit = max_study_runs()
    if sum(cells) > limit:
        sizes = " + ".join(f"{c:,}" for c in cells[:6]) + (" + ..." if len(cells) > 6 else "")
        sizes = f" ({sizes})" if len(cells) > 1 else ""
        raise RecipeError(f"{path}: the grids plan {sum(cells):,} runs{sizes}, more than the limit of {limit:,}; "
                          f"split the study into smaller ones, or raise the limit with EBTL_MAX_STUDY_RUNS")
    total = sum(cells)
    base = path.parent
    recipe_path = resolved(base / spec.recipe)
    common = dict(spec.set)
    teachers: dict[str, Item] = {}
    items: list[Item] = []
    for g, grid in enumerate(spec.grids, 1):
        for axes in _expand(grid):
            cell = ", ".join(f"{k}={_fmt(v)}" for k, v in axes.items())
            flat = _flatten_axes(axes)
            teacher_over = {k.removeprefix("teacher."): v for k, v in flat.items() if k.startswith("teacher.")}
            run_over = {**common, **{k: v for k, v in flat.items() if not k.startswith("teacher.")}}
            teacher: Item | str | None = None
            if isinstance(spec.teacher, TeacherSpec):
                t_over = {**spec.teacher.set, **({"seed": spec.teacher.seed} if spec.teacher.seed is not None else {}),
                          **teacher_over}
                t_axes = {f"teacher.{k}": v for k, v in teacher_over.items()}
                t_name = f"{spec.name}/teacher" + (f"-{_label(t_axes)}" if t_axes else "")
                if t_name not in teachers:
                    with _in_study(path, f"teacher{' (' + cell + ')' if t_axes else ''}"):
                        teachers[t_name] = _item(t_name, "teacher", resolved(base / spec.teacher.recipe), t_over, t_axes)
                teacher = teachers[t_name]
            elif spec.teacher is not None:
                if teacher_over:
                    raise RecipeError(f"{path}: teacher.* axes need a teacher recipe, not the run {spec.teacher!r}")
                teacher = str(spec.teacher)
            with _in_study(path, f"grid {g}" + (f" ({cell})" if cell else "")):
                item = _item(f"{spec.name}/{_label(axes)}", None, recipe_path, run_over, axes, teacher)
            items.append(item)
            if on_progress is not None:
                on_progress(len(items), total)
    counts = collections.Counter(i.name for i in items)
    dup = sorted(n for n, c in counts.items() if c > 1)
    if dup:
        raise RecipeError(f"{path}: the grids plan {dup[0]} more than once; grids must not overlap")
    # a grid without teacher.* axes plans `teacher`, another `teacher-ts0`: one run when they resolve alike
    first: dict[str, Item] = {}
    for name, t in list(teachers.items()):
        same = first.setdefault(t.recipe_hash(), t)
        if same is not t:
            del teachers[name]
            for item in items:
                if item.teacher is t:
                    item.teacher = same
    return Study(spec.name, path, [*teachers.values(), *items], list(teachers.values()))


@contextlib.contextmanager
def _in_study(path: Path, where: str):
    """A planned recipe that does not validate is the study file's mistake: say the file and the grid
    cell (or the teacher) first, the recipe's own path only where the message is about that file."""
    try:
        yield
    except RecipeError as exc:
        raise RecipeError(f"{path}: {where}: {exc}") from None


def _item(name, kind, recipe_path, overrides: dict, axes, teacher=None) -> Item:
    over = _overrides(overrides)
    try:
        recipe = load_recipe(recipe_path, over)  # validates now: a study with a bad cell fails before training
    except RecipeError as exc:   # "<recipe path>: <what>": the caller names the study and cell instead
        raise RecipeError(str(exc).removeprefix(f"{recipe_path}: ")) from None
    if kind is not None and recipe.kind != kind:
        raise RecipeError(f"{recipe_path} is a {recipe.kind} recipe, but the study uses it as a {kind}")
    if recipe.kind == "transfer" and teacher is None and recipe.transfer.teacher is None and recipe.transfer.method != "none":
        raise RecipeError(f"{name}: method {recipe.transfer.method!r} needs a teacher; give the study a `teacher:`")
    item = Item(name, recipe.kind, recipe_path, over, axes, teacher, recipe.train.budget, recipe.env.family)
    item._resolved[None] = recipe   # what resolve() would load again
    return item


# ---------------------------------------------------------------- finding and claiming runs

#: what claiming and status need of a run (not its recipe text: a study polls these every pass)
_CLAIM_COLUMNS = ["id", "name", "kind", "status", "recipe_hash", "current_step"]


def _runs_by_hash(store, full: bool = False) -> dict[str, list[dict]]:
    """Every run by its recipe hash: ``full``, every column as pandas gives it (reports); else the
    columns a claim or a status needs, as plain values (no pandas: ``ebtl study status`` stays light)."""
    out: dict[str, list[dict]] = {}
    records = store.list_runs().to_dict("records") if full else store.run_records(columns=_CLAIM_COLUMNS)
    for run in records:
        out.setdefault(run["recipe_hash"], []).append(run)
    return out


def teacher_run_id(item: Item, store, index: dict | None = None) -> int | None:
    """The finished run of an item's teacher (None while it is not trained yet)."""
    t = item.teacher
    if t is None:
        return None
    if isinstance(t, str):
        run = lookup_run(store, t, "teacher")
        return int(run["id"]) if run["status"] == "finished" else None
    found = find_run(t, store, index)
    return int(found["id"]) if found is not None and found["status"] == "finished" else None


def find_run(item: Item, store, index: dict | None = None) -> dict | None:
    """The run that is this item (same resolved recipe hash): a finished one first, else the newest."""
    tid = None
    if item.kind == "transfer" and item.teacher is not None:
        tid = teacher_run_id(item, store, index)
        if tid is None:
            return None
    index = index if index is not None else _runs_by_hash(store)
    same = [r for r in index.get(item.recipe_hash(tid), []) if r["kind"] == item.kind]
    if not same:
        return None
    finished = [r for r in same if r["status"] == "finished"]
    return (finished or sorted(same, key=lambda r: r["id"]))[-1]


@dataclass
class Claim:
    """What this process may do with an item now."""

    action: str                 # train | skip | wait
    reason: str = ""
    job: Any = None


def claim(item: Item, store, device: str = "cpu", index: dict | None = None, population: int = 1) -> Claim:
    """Finished -> skip; owned by a live process -> wait; unfinished and free -> resume it; none ->
    create it (its stored recipe saying ``train.population: population``, the size of the group it
    will train in; an execution setting, not part of its identity). Atomic against other processes
    (a claim or a unique name); ``index`` (runs by recipe hash) is only a hint, looked at afresh
    when the hint turns out stale."""
    from ebtl_core import runs
    tid = None
    if item.kind == "transfer" and item.teacher is not None:
        tid = teacher_run_id(item, store, index)
        if tid is None:
            t = item.teacher
            trun = store.get_run(t) if isinstance(t, str) else find_run(t, store, index)
            if trun is not None and trun["status"] == "failed":
                return Claim("skip", f"its teacher {trun['name']} failed")
            return Claim("wait", "its teacher is not trained yet")
    recipe = item.resolve(tid)
    if population > 1:
        recipe = recipe.model_copy(update={"train": recipe.train.model_copy(update={"population": population})})
    identity = item.recipe_hash(tid)   # population is an execution key: not part of it
    for attempt in range(5):
        if index is None or attempt:
            index = _runs_by_hash(store)
        existing = [r for r in index.get(identity, []) if r["kind"] == item.kind]
        done = [r for r in existing if r["status"] == "finished"]
        budget = recipe.train.budget
        if done and all(int(r["current_step"] or 0) < budget for r in done):
            # a prefix run (train.stop_at) the study now wants further: continue the same run
            run = max(done, key=lambda r: int(r["current_step"] or 0))
            if store.claim_run(run["id"], extend_to=budget):
                return Claim("train", f"continue run {run['id']} from step {int(run['current_step']):,} to {budget:,}",
                             runs.resume(store, run["id"], device, stop_at=budget))
            if attempt == 0:
                continue
            return Claim("wait", "another process is continuing it")
        if done:
            return Claim("skip", "finished")
        for run in sorted(existing, key=lambda r: r["id"]):
            if store.claim_run(run["id"]):
                return Claim("train", f"resume run {run['id']}", runs.resume(store, run["id"], device))
        if existing:
            if attempt == 0:
                continue  # the hint may be old: look again before waiting
            return Claim("wait", "another process is training it")
        name = item.name
        try:
            taken = store.get_run(name)
        except StoreError:  # no run of that name
            taken = None
        if taken is not None and taken["recipe_hash"] != identity:
            name = f"{item.name}#{identity[:8]}"   # the readable name belongs to another configuration
        try:
            make = runs.new_teacher if item.kind == "teacher" else runs.new_transfer
            return Claim("train", "new", make(store, recipe, name=name, recipe_path=str(item.recipe_path),
                                              command=f"ebtl study run {item.name.split('/')[0]}", device=device))
        except StoreError as exc:
            if "already exists" not in str(exc):
                raise
            # another process created it between our look and our insert: look again
    return Claim("wait", "contended")


# ---------------------------------------------------------------- the worker loop and the plan

def _fresh_group_key(item: Item, store, index: dict) -> str | None:
    """For an item no run exists for yet (and whose teacher is trained): the hash of its resolved
    recipe but for the seed, i.e. which planned runs may train together as one population. None for
    anything else (it is claimed on its own)."""
    tid = None
    if item.kind == "transfer" and item.teacher is not None:
        tid = teacher_run_id(item, store, index)
        if tid is None:
            return None
    if index.get(item.recipe_hash(tid)):
        return None
    return item.resolve(tid).model_copy(update={"seed": 0}).hash()


def _groups(pending: list[Item], store, index: dict, population: int) -> list[list[Item]]:
    """The pending items in plan order, as groups: up to ``population`` fresh items that differ only
    in their seed train together; everything else is a group of one."""
    if population <= 1:
        return [[item] for item in pending]
    keys = {item.name: _fresh_group_key(item, store, index) for item in pending}
    groups: list[list[Item]] = []
    open_group: dict[str, list[Item]] = {}
    for item in pending:
        key = keys[item.name]
        if key is None:
            groups.append([item])
            continue
        group = open_group.get(key)
        if group is None or len(group) >= population:
            group = open_group[key] = []
            groups.append(group)
        group.append(item)
    return groups


def work(study: Study, store, device: str = "cpu", on_event: Callable[[str, Item, str], None] | None = None,
         on_progress_for: Callable[[Item, Any], Callable] | None = None, poll_s: float = 2.0,
         only: set[str] | None = None, population: int = 1) -> dict[str, list[str]]:
    """Train every item this process can claim, in plan order, until none is left to train or to
    wait for. Returns the names per outcome (trained, skipped, failed).

    ``population`` > 1: planned runs that nobody has started and that differ only in their seed are
    created and trained together, up to that many at a time, as one population (``ebtl_core.population``;
    each is still its own run). Runs to resume are resumed on their own."""
    from ebtl_core.runs import PopulationJob
    on_event = on_event or (lambda *a: None)
    done: dict[str, list[str]] = {"trained": [], "skipped": [], "failed": []}
    pending = [i for i in study.items if only is None or i.name in only]
    while pending:
        waiting = []
        index = _runs_by_hash(store)   # one look per pass; claims stay atomic
        for group in _groups(pending, store, index, population):
            trains: list[tuple[Item, Claim]] = []
            for item in group:
                c = claim(item, store, device, index, population=len(group))
                if c.action == "skip":
                    done["skipped"].append(item.name)
                    on_event("skip", item, c.reason)
                elif c.action == "wait":
                    waiting.append(item)
                else:
                    trains.append((item, c))
            fresh = [(i, c) for i, c in trains if c.reason == "new"]
            if len(group) > 1 and len(fresh) > 1:   # train the fresh ones together
                jobs = [c.job for _, c in fresh]
                units = [([i for i, _ in fresh], PopulationJob(store, jobs), jobs[0], "new, in a population")]
                units += [([i], c.job, c.job, c.reason) for i, c in trains if c.reason != "new"]
            else:
                units = [([i], c.job, c.job, c.reason) for i, c in trains]
            for items, job, first, reason in units:
                for item in items:
                    on_event("start", item, reason)
                try:
                    progress = on_progress_for(items[0], first) if on_progress_for else None
                    job.run(progress)
                    for item in items:
                        done["trained"].append(item.name)
                        on_event("done", item, "")
                except KeyboardInterrupt:
                    raise
                except Exception as exc:  # noqa: BLE001 - recorded on the runs; the study goes on
                    for item in items:
                        done["failed"].append(item.name)
                        on_event("failed", item, f"{type(exc).__name__}: {exc}".splitlines()[0])
        if len(waiting) == len(pending):
            time.sleep(poll_s)   # everything left is someone else's or waits on a teacher
        pending = waiting
    return done


def status(study: Study, store) -> list[dict]:
    """One row per planned run: its name, kind, run id/name if any, status and steps."""
    index = _runs_by_hash(store)
    rows = []
    for item in study.items:
        run = find_run(item, store, index)
        rows.append({"item": item.name, "kind": item.kind, "status": run["status"] if run else "planned",
                     "run_id": int(run["id"]) if run else None, "run": run["name"] if run else None,
                     "step": int(run["current_step"] or 0) if run else 0, "steps": item.steps,
                     **{k: (str(v) if isinstance(v, dict) else v) for k, v in item.axes.items()}})
    return rows


def throughput(store, family: str, kind: str) -> tuple[float, bool]:
    """Env steps/s per process of a run's budget (its fixed RUN_START_S left out), from this database's
    finished runs of the family and kind; else FALLBACK_STEPS_PER_S. Returns (rate, measured)."""
    import pandas as pd
    import yaml
    runs = store.list_runs(kind=kind, status="finished",
                           columns=["recipe_text", "current_step", "started_at", "finished_at"])
    if not runs.empty:   # the family each run was built from (its stored recipe), not a guess from its label
        load = getattr(yaml, "CSafeLoader", yaml.SafeLoader)   # libyaml where installed: pure-Python parsing took ~15 ms a run here
        runs = runs[[((yaml.load(t, Loader=load) or {}).get("env") or {}).get("family") == family for t in runs["recipe_text"]]]
    if not runs.empty:
        secs = (pd.to_datetime(runs["finished_at"]) - pd.to_datetime(runs["started_at"])).dt.total_seconds()
        ok = secs > 0
        if ok.any():
            budget_s = (secs[ok] - RUN_START_S).clip(lower=0.25 * secs[ok])
            return float(runs.loc[ok, "current_step"].sum() / budget_s.sum()), True
    return FALLBACK_STEPS_PER_S.get(family, 2000.0), False


def plan(study: Study, store, jobs: int) -> list[dict]:
    """Every planned run with its status, the env steps it has left and a time estimate: RUN_START_S
    plus its steps at :func:`throughput`, scheduled on ``jobs`` workers in plan order, a student not
    before its teacher is finished (``start_s`` / ``end_s``: seconds from the start of the training)."""
    rows = status(study, store)
    rates: dict[tuple[str, str], tuple[float, bool]] = {}
    free = [0.0] * max(1, jobs)
    ends: dict[str, float] = {}
    out = []
    for row, item in zip(rows, study.items):
        left = 0 if row["status"] == "finished" else max(0, item.steps - row["step"])
        key = (item.family, item.kind)
        if key not in rates:
            rates[key] = throughput(store, *key)
        rate, measured = rates[key]
        seconds = 0.0 if row["status"] == "finished" else RUN_START_S + left / rate
        teacher = item.teacher.name if isinstance(item.teacher, Item) else None
        start = 0.0
        if seconds:
            worker = min(range(len(free)), key=free.__getitem__)
            start = max(free[worker], ends.get(teacher, 0.0))
            free[worker] = start + seconds
        ends[item.name] = start + seconds
        out.append({"item": item.name, "kind": item.kind, "status": row["status"], "steps_left": left,
                    "seconds": seconds, "start_s": start, "end_s": start + seconds, "teacher": teacher,
                    "steps_per_s": rate, "measured": measured, "family": item.family})
    return out


def plan_summary(study: Study, store, jobs: int, rows: list[dict] | None = None) -> dict:
    """How many runs and env steps the study plans, how many are done, and an estimate of the time
    (:func:`plan`'s schedule plus PROCESS_START_S; 0 when nothing is left to train)."""
    rows = plan(study, store, jobs) if rows is None else rows
    todo = [r for r in rows if r["status"] != "finished"]
    makespan = max((r["end_s"] for r in todo), default=0.0)
    rates = {(r["family"], r["kind"]): (r["steps_per_s"], r["measured"]) for r in todo}
    return {"runs": len(rows), "teachers": len(study.teachers), "finished": len(rows) - len(todo), "to_train": len(todo),
            "env_steps": sum(i.steps for i in study.items), "env_steps_left": sum(r["steps_left"] for r in todo),
            "estimate_s": makespan + PROCESS_START_S if todo else 0.0, "rates": rates,
            "waits_for_teachers": any(r["teacher"] is not None and r["start_s"] > 0 for r in todo)}


def study_runs(study: Study, store) -> "Any":
    """The finished runs of a study's planned items, with their item names and axis values."""
    import pandas as pd
    index = _runs_by_hash(store, full=True)   # reports read the recipes
    rows = []
    for item in study.items:
        run = find_run(item, store, index)
        if run is not None and run["status"] == "finished":
            rows.append({**run, "item": item.name, **{f"axis:{k}": v for k, v in item.axes.items()}})
    return pd.DataFrame(rows)


__all__ = ["Study", "Item", "load_study", "claim", "work", "status", "plan", "plan_summary", "study_runs", "RunError"]
