"""Use cases: start a teacher run, start a transfer run, resume a run, load a teacher, name runs.

The CLI (and studies) call only this layer; ``runner`` holds the training loop. Each use case
checks what it can before it writes anything, creates the run row, and returns a ``Job`` whose
``run()`` trains it:

    job = new_transfer(store, recipe, name=None, recipe_path=path, command=cmd)
    summary = job.run(on_progress=print)
"""
from __future__ import annotations

import fnmatch
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np
import torch

from ebtl_core import checkpoints
from ebtl_core.energy import score_states
from ebtl_core.envs import env_label, make_env
from ebtl_core.errors import RunError, lookup_run
from ebtl_core.methods import Teacher, get
from ebtl_core.nets import tanh_saturation
from ebtl_core.provenance import git_dirty, git_revision
from ebtl_core.recipe import Recipe, stored_recipe
from ebtl_core.store import StoreError
from ebtl_core.runner import Progress, Runner, build_net


def run_name(base: str, method: str | None, seed: int) -> str:
    """``<base>-<method>-s<seed>`` for students, ``<base>-s<seed>`` for teachers."""
    return f"{base}-{method}-s{seed}" if method else f"{base}-s{seed}"


def default_name(recipe: Recipe, recipe_path: str | None = None) -> str:
    """A run's name when none is given: ``run_name`` of the recipe's name (or file stem), method and
    seed (the store makes it unique with a numeric suffix)."""
    base = recipe.name or Path(recipe_path or "run").stem
    return run_name(base, recipe.transfer.method if recipe.kind == "transfer" else None, recipe.seed)


def create_run(store, recipe: Recipe, *, name: str | None, recipe_path: str | None, command: str | None,
               teacher: Teacher | None = None, device: str = "cpu", note: str | None = None,
               tags: dict[str, str] | None = None) -> int:
    """The run's row: its resolved recipe and hash, env label, seed, teacher and provenance; ``note``
    and ``tags`` are metadata (not its identity), written with it."""
    store.artifacts_dir  # noqa: B018 - refuses an artifacts path that cannot hold checkpoints before a row is written
    method = recipe.transfer.method if recipe.kind == "transfer" else None
    fields = dict(kind=recipe.kind, env=env_label(recipe.env), seed=recipe.seed, recipe_text=recipe.to_yaml(),
                  recipe_hash=recipe.hash(), total_steps=recipe.train.budget, method=method,
                  teacher_run_id=teacher.run_id if teacher else None, recipe_path=recipe_path, command=command,
                  git_rev=git_revision(), git_dirty=git_dirty(), device=device, note=note, tags=tags)
    if name is not None:
        return store.create_run(name=name, **fields)
    return store.create_run(name=default_name(recipe, recipe_path), unique=True, **fields)


# ---------------------------------------------------------------- teachers

def load_teacher(store, ref, step: int | None = None, device: torch.device | str = "cpu") -> Teacher:
    """A finished teacher run (id or name) as a frozen Teacher, from its checkpoint at ``step``
    (None: the final one), sha256-verified and loaded tensors-only."""
    device = torch.device(device)
    ck = teacher_checkpoint(store, ref, step, device)
    run, recipe, state = ck.run, ck.recipe, ck.state
    if ck.final:
        scores = store.energy_scores(run["id"])
    else:  # an earlier checkpoint scores the training states it kept itself
        scores = score_states(ck.net, ck.kept_states(), recipe.energy.temperature, device)
    if len(scores) == 0:
        raise RunError(f"teacher run {run['id']} has no stored energy scores; it must finish training to store them")
    return Teacher(ck.net, np.asarray(scores), recipe.energy.temperature, run["id"], ck.step,
                   tuple(state["obs_shape"]), int(state["num_actions"]), run["env"], run["name"])


class TeacherCheckpoint(NamedTuple):
    """A finished teacher run's checkpoint, verified and loaded, with the network built from it."""

    run: dict
    recipe: Recipe
    step: int
    final: bool        # the run's last checkpoint (its energy scores are the stored ones)
    state: dict
    net: torch.nn.Module

    def kept_states(self) -> np.ndarray:
        """The training states the checkpoint kept that tau is taken over (``train.score_states``)."""
        return np.asarray(self.state["states"][-self.recipe.train.score_states:])


def teacher_checkpoint(store, ref, step: int | None = None, device: torch.device | str = "cpu") -> TeacherCheckpoint:
    """The checkpoint of a finished teacher run (id or name) at ``step`` (None: the final one)."""
    run = lookup_run(store, ref, "teacher")
    if run["kind"] != "teacher":
        raise RunError(f"run {run['id']} ({run['name']}) is a {run['kind']} run, not a teacher; see `ebtl list runs --kind teacher`")
    if run["status"] != "finished":
        raise RunError(f"teacher run {run['id']} ({run['name']}) is {run['status']}, not finished; resume it with `ebtl resume {run['id']}`")
    recipe = stored_recipe(run)
    ckpts = store.checkpoints(run["id"])
    if ckpts.empty:
        raise RunError(f"teacher run {run['id']} has no checkpoints")
    if step is None:
        row = ckpts.sort_values("step").iloc[-1]
    else:
        match = ckpts[ckpts["step"] == step]
        if match.empty:
            raise RunError(f"teacher run {run['id']} has no checkpoint at step {step}; it has {', '.join(map(str, ckpts['step']))}")
        row = match.iloc[0]
    state = checkpoints.load(store, row, device, f"teacher checkpoint (run {run['id']}, step {row['step']})")
    net = build_net(recipe, state["obs_shape"], state["num_actions"]).to(device)
    net.load_state_dict(state["net"])
    return TeacherCheckpoint(run, recipe, int(row["step"]), int(row["step"]) == int(ckpts["step"].max()), state, net)


def policy_head_saturation(store, ref, threshold: float = 0.999) -> float:
    """:func:`ebtl_core.nets.tanh_saturation` of a finished teacher's final network over the
    training states its final checkpoint kept (NaN if it kept none)."""
    ck = teacher_checkpoint(store, ref)
    if ck.state.get("states") is None or len(ck.state["states"]) == 0:
        return float("nan")
    return tanh_saturation(ck.net, torch.as_tensor(ck.kept_states()), threshold)


def check_teacher_fits(teacher: Teacher, recipe: Recipe, allow_mismatch: bool = False) -> None:
    """Refuse a teacher whose observations/actions do not fit the target env, or (unless
    ``allow_mismatch``) whose source task is not one ``transfer.teacher_envs`` names."""
    probe = make_env(recipe.env, seed=0, num_envs=1)
    shape, actions = tuple(probe.obs_shape), probe.num_actions
    probe.close()
    if teacher.obs_shape != shape or teacher.num_actions != actions:
        raise RunError(f"teacher run {teacher.run_id} was trained on observations {teacher.obs_shape} with "
                       f"{teacher.num_actions} actions, but the target env has {shape} and {actions}; "
                       f"use a teacher trained with the same grid size/observation/layout")
    # the method's own requirement (fine-tuning copies the weights), before any run row is written
    problem = get(recipe.transfer.method).teacher_mismatch(build_net(recipe, shape, actions), teacher)
    if problem is not None:
        raise RunError(problem)
    wanted = recipe.transfer.teacher_envs
    if wanted and not allow_mismatch and not any(fnmatch.fnmatchcase(teacher.env_label, p) for p in wanted):
        raise RunError(f"teacher run {teacher.run_id} ({teacher.name}) was trained on {teacher.env_label}, but this "
                       f"transfer expects a teacher from {' or '.join(wanted)} (transfer.teacher_envs); "
                       f"pass --allow-teacher-mismatch to use it anyway")


# ---------------------------------------------------------------- jobs

@dataclass
class Job:
    """A run ready to train (new or resumed)."""

    store: object
    run_id: int
    recipe: Recipe
    teacher: Teacher | None
    device: str
    resume: bool = False
    start_step: int = 0

    def run(self, on_progress: Callable[[Progress], None] | None = None,
            on_notice: Callable[[str], None] | None = None) -> dict:
        runner = Runner(self.recipe, self.store, self.run_id, None, self.device, self.teacher, on_progress, on_notice)
        summary = runner.run(resume=self.resume)
        summary["start_step"] = runner.s0   # where this stretch began: the checkpoint a resume restored
        return summary


@dataclass
class PopulationJob:
    """Several runs of one recipe (seeds s, s+1, ...) to train in one process in lockstep
    (``ebtl_core.population``); ``jobs`` are the members' own Jobs."""

    store: object
    jobs: list[Job]

    def __post_init__(self):
        # the members are one recipe but for the seed, so one teacher run: share one frozen teacher
        # object, which the population runs once per step for all of them
        for j in self.jobs[1:]:
            if j.teacher is not None:
                j.teacher = self.jobs[0].teacher

    @property
    def run_ids(self) -> list[int]:
        return [j.run_id for j in self.jobs]

    @property
    def start_step(self) -> int:
        return min(j.start_step for j in self.jobs)

    def run(self, on_progress: Callable[[Progress], None] | None = None,
            on_notice: Callable[[str], None] | None = None) -> list[dict]:
        from ebtl_core.population import Population
        members = [Runner(j.recipe, self.store, j.run_id, None, j.device, j.teacher, None, on_notice) for j in self.jobs]
        summaries = Population(members, on_progress, on_notice).run(resume=self.jobs[0].resume)
        for member, summary in zip(members, summaries):
            summary["start_step"] = member.s0
        return summaries


def population_recipes(recipe: Recipe) -> list[Recipe]:
    """The members of ``train.population``: the recipe with seeds s, s+1, ..., s+P-1."""
    return [recipe.model_copy(update={"seed": recipe.seed + i}) for i in range(recipe.train.population)]


def new_population(store, recipe: Recipe, *, kind: str, name: str | None = None, recipe_path: str | None = None,
                   command: str | None = None, device: str = "cpu", allow_teacher_mismatch: bool = False,
                   note: str | None = None, tags: dict[str, str] | None = None) -> PopulationJob:
    """``train.population`` runs of a teacher (``kind="teacher"``) or transfer recipe, one per seed,
    each its own run row (named ``<name>-s<seed>`` with ``name``, else by default); a teacher is
    loaded once and shared. A recipe of the other kind is refused before any row is written."""
    check_kind(recipe, kind, recipe_path)
    recipes = population_recipes(recipe)
    if name is not None:
        names = [run_name(name, None, r.seed) for r in recipes]
        taken = []
        for n in names:
            try:
                store.get_run(n)
            except StoreError:  # not found: free
                continue
            taken.append(n)
        if taken:
            raise RunError(f"run name {taken[0]!r} is taken; pick another --name for the population")
    else:
        names = [None] * len(recipes)
    jobs: list[Job] = []
    teacher = None
    for r, n in zip(recipes, names):
        if recipe.kind == "teacher":
            jobs.append(new_teacher(store, r, name=n, recipe_path=recipe_path, command=command, device=device,
                                    note=note, tags=tags))
        else:
            jobs.append(new_transfer(store, r, name=n, recipe_path=recipe_path, command=command, device=device,
                                     allow_teacher_mismatch=allow_teacher_mismatch, teacher=teacher, note=note, tags=tags))
            teacher = jobs[-1].teacher  # one frozen teacher for all members: one forward per step
    return PopulationJob(store, jobs)


def new_teacher(store, recipe: Recipe, *, name: str | None = None, recipe_path: str | None = None,
                command: str | None = None, device: str = "cpu", note: str | None = None,
                tags: dict[str, str] | None = None) -> Job:
    check_kind(recipe, "teacher", recipe_path)
    run_id = create_run(store, recipe, name=name, recipe_path=recipe_path, command=command, device=device, note=note,
                        tags=tags)
    return Job(store, run_id, recipe, None, device)


def check_kind(recipe: Recipe, kind: str, recipe_path: str | None = None) -> None:
    """A recipe of the other kind is refused (before any database is touched)."""
    if recipe.kind != kind:
        use = "`ebtl transfer`" if recipe.kind == "transfer" else "`ebtl teacher train`"
        raise RunError(f"{recipe_path or 'the recipe'} is a {recipe.kind} recipe; use {use} for it")


def check_transfer(recipe: Recipe, recipe_path: str | None = None) -> None:
    """What a transfer recipe must be before any database is touched: a transfer, with a teacher if
    its method needs one."""
    check_kind(recipe, "transfer", recipe_path)
    t = recipe.transfer
    if t.teacher is None and get(t.method).needs_teacher:
        raise RunError(f"method {t.method!r} needs a teacher: pass --teacher RUN (see `ebtl list runs --kind teacher`)")


def new_transfer(store, recipe: Recipe, *, name: str | None = None, recipe_path: str | None = None,
                 command: str | None = None, device: str = "cpu", allow_teacher_mismatch: bool = False,
                 teacher: Teacher | None = None, note: str | None = None, tags: dict[str, str] | None = None) -> Job:
    """A transfer run; ``teacher``: one already loaded for this recipe (a population's members share it)."""
    check_transfer(recipe, recipe_path)
    t = recipe.transfer
    if teacher is None and (get(t.method).needs_teacher or t.teacher is not None):
        teacher = load_teacher(store, t.teacher, t.teacher_step, device)
        check_teacher_fits(teacher, recipe, allow_teacher_mismatch)
    run_id = create_run(store, recipe, name=name, recipe_path=recipe_path, command=command, teacher=teacher, device=device,
                        note=note, tags=tags)
    return Job(store, run_id, recipe, teacher, device)


def resume(store, ref, device: str = "cpu", stop_at: int | None = None) -> Job:
    """An interrupted, failed or stale run, to continue from its newest intact checkpoint; with
    ``stop_at``, also a finished prefix run (``train.stop_at``), continued to that step (at most its
    train.steps: its schedules never change, so the continued run is the full run's first part)."""
    info = lookup_run(store, ref)
    # the recipe is read before the claim only where the checks need it: a live run is refused first
    recipe = stored_recipe(info) if stop_at is not None or info["status"] == "finished" else None
    if stop_at is not None:
        if stop_at > recipe.train.steps:
            raise RunError(f"--stop-at {stop_at:,} is past run {info['id']}'s train.steps ({recipe.train.steps:,}), the "
                           f"horizon of its schedules; a longer run is another experiment (a new run with more train.steps)")
        if stop_at <= int(info["current_step"]):
            raise RunError(f"run {info['id']} ({info['name']}) is at step {int(info['current_step']):,} already; "
                           f"--stop-at must be past it")
    if info["status"] == "finished" and stop_at is None:
        more = (f": it stopped at train.stop_at = {recipe.train.stop_at:,} of train.steps = {recipe.train.steps:,}; "
                f"`ebtl resume {info['id']} --stop-at N` continues it" if recipe.train.budget < recipe.train.steps else "")
        raise RunError(f"run {info['id']} ({info['name']}) is already finished{more}")
    # take the run over in one compare-and-swap before touching it: resuming a live run would delete
    # the rows it is writing, and two resumes of one run must not both go ahead
    if not store.claim_run(info["id"], extend_to=stop_at):
        store.require_not_live(info)
        raise RunError(f"run {info['id']} ({info['name']}) was just taken over by another process; see `ebtl show run {info['id']}`")
    if recipe is None:
        recipe = stored_recipe(info)
    if stop_at is not None:  # an execution key: the run keeps its identity (recipe_hash)
        recipe = recipe.model_copy(update={"train": recipe.train.model_copy(update={"stop_at": stop_at})})
        store.update_run(info["id"], recipe_text=recipe.to_yaml(), total_steps=recipe.train.budget)
    teacher = None
    if info["teacher_run_id"] is not None:
        teacher = load_teacher(store, info["teacher_run_id"], recipe.transfer.teacher_step, device)
    # it continues from its newest checkpoint (the runner falls back to an older one, with a note, if that is damaged)
    ckpt = store.latest_checkpoint(info["id"])
    return Job(store, int(info["id"]), recipe, teacher, device, resume=True, start_step=int(ckpt["step"]) if ckpt else 0)


def resume_many(store, refs: list, device: str = "cpu") -> tuple[PopulationJob | None, list[int], str | None]:
    """Several runs to resume: as one population when they are one recipe but for the seed, share
    their teacher and sit at the same checkpoint step; otherwise one by one. Returns (population or
    None, the run ids to ``resume`` one by one (each claimed only when its turn comes), a one-line
    note saying why not a population, or None)."""
    infos = [lookup_run(store, ref) for ref in refs]
    ids = [int(i["id"]) for i in infos]
    if len(set(ids)) != len(ids):
        raise RunError(f"run {next(i for i in ids if ids.count(i) > 1)} is named twice")
    for info in infos:
        if info["status"] == "finished":
            raise RunError(f"run {info['id']} ({info['name']}) is already finished")

    def same_but_seed(info) -> str:
        return stored_recipe(info).model_copy(update={"seed": 0}).hash()
    steps = []
    for i in ids:
        row = store.latest_checkpoint(i)
        steps.append(int(row["step"]) if row is not None else 0)
    why = None
    if len({same_but_seed(i) for i in infos}) > 1 or len({i["teacher_run_id"] for i in infos}) > 1:
        why = f"runs {', '.join(map(str, ids))} are not one recipe but for the seed; resuming them one by one"
    elif len(set(steps)) > 1:
        at = ", ".join(f"{i} at {s:,}" for i, s in zip(ids, steps))
        why = f"runs {at} sit at different checkpoint steps; resuming them one by one"
    if why is not None:
        return None, ids, why
    return PopulationJob(store, [resume(store, i, device) for i in ids]), [], None
