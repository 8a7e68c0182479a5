"""Train a stored run again from the recipe it recorded (its teacher first, the same way) into another
database, and compare every row the two recorded: the check that the same recipe and seed give the
same numbers with this code (``ebtl reproduce RUN``).

What is compared: the step, episode, evaluation and metric rows, the teacher's energy scores and OOD
scores, and the checkpoint steps, ids and timestamps aside. A column the stored run never filled (a
database older than it) is left out and said; anything else must be equal, bit for bit. A run that was
stopped (Ctrl-C, SIGTERM) and resumed has one checkpoint more than its schedule, at the stop: it is
not part of its results, so it is left out of the comparison and said apart (``Comparison.stops``).

Bit identity is expected only where every segment of the stored runs trained on this platform
(``expectation``: the CPU, torch's kernel ISA, library versions, threads; ebtl_core/provenance.py).
On another platform the numbers drift in the last bits and a sampled action flips sooner or later,
after which the two runs are different samples of one experiment; ``agreement`` then says how far
they agree: the first step where an action differs, the largest float difference before it, and the
AUC / final-return difference beside the seed-to-seed spread of the stored run's configuration.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import pandas as pd

from ebtl_core.errors import RunError
from ebtl_core.provenance import numeric_platform, platform_differences
from ebtl_core.recipe import stored_recipe

UNCOMPARED = ("id", "run_id", "created_at")
SORT_KEYS = {"steps": ["global_step", "env_index"], "episodes": ["global_step", "env_index"],
             "evaluations": ["step"], "metrics": ["step", "name"]}


@dataclass
class Comparison:
    """One table of one run: its row counts in the stored run and in the rerun, and what differs."""

    run: str
    table: str
    rows: int
    rerun_rows: int
    same: bool
    detail: str = ""
    #: the stored run's stop checkpoints (a Ctrl-C / SIGTERM stop, then a resume): steps with a checkpoint
    #: the schedule does not have, which the rerun (never stopped) lacks; not part of the run's results
    stops: tuple[int, ...] = ()


def retrain(source, target, run_id: int, device: str = "cpu", train: Callable | None = None,
            on_notice: Callable[[str], None] | None = None, done: dict[int, int] | None = None) -> dict[int, int]:
    """Train ``run_id`` of ``source`` again in ``target`` from its stored recipe, its teacher first
    (recursively); ``train(job)`` trains one prepared job (default ``job.run()``; the CLI shows a
    progress bar). Returns {source run id: rerun id} for every run trained."""
    train = train or (lambda job: job.run())
    from ebtl_core.runs import new_teacher, new_transfer
    info = source.get_run(run_id)
    if done is None:  # the top call: every name it will make must be free before anything trains
        done = {}
        chain = [info] + ([source.get_run(int(info["teacher_run_id"]))] if info["teacher_run_id"] is not None else [])
        for run in chain:
            if _has_run(target, run["name"]):
                raise RunError(f"the database to retrain into already has a run named {run['name']!r}: give --into "
                               f"an empty database, or leave --into out for a scratch one")
    if info["status"] != "finished":
        raise RunError(f"run {info['id']} ({info['name']}) is {info['status']}, not finished: "
                       f"there is nothing complete to compare; `ebtl resume {info['id']}` first")
    recipe = stored_recipe(info)
    if recipe.train.population > 1:
        if on_notice is not None:
            on_notice(f"run {info['id']} was trained in a population of {recipe.train.population}; it is retrained "
                      f"alone, and a member's rollout rounds differently from a lone run's: expect differences")
        recipe = recipe.model_copy(update={"train": recipe.train.model_copy(update={"population": 1})})
    if info["kind"] == "transfer" and info["teacher_run_id"] is not None:
        t_id = int(info["teacher_run_id"])
        if t_id not in done:
            retrain(source, target, t_id, device, train, on_notice, done)
        recipe = recipe.model_copy(update={"transfer": recipe.transfer.model_copy(update={"teacher": str(done[t_id])})})
        job = new_transfer(target, recipe, name=info["name"], command="ebtl reproduce", device=device,
                           allow_teacher_mismatch=True)  # the stored run already passed (or overrode) the check
    elif info["kind"] == "teacher":
        job = new_teacher(target, recipe, name=info["name"], command="ebtl reproduce", device=device)
    else:
        job = new_transfer(target, recipe, name=info["name"], command="ebtl reproduce", device=device)
    if on_notice is not None:
        on_notice(f"retraining run {info['id']} ({info['name']}, {recipe.train.steps:,} steps)")
    train(job)
    done[int(info["id"])] = job.run_id
    return done


def _has_run(store, name: str) -> bool:
    from ebtl_core.store import StoreError
    try:
        store.get_run(name)
    except StoreError:
        return False
    return True


def _tables(store, run_id: int) -> dict[str, pd.DataFrame]:
    out = {"steps": store.steps(run_id), "episodes": store.episodes(run_id), "evaluations": store.evaluations(run_id),
           "metrics": store.metrics(run_id)}
    out["energy scores"] = pd.DataFrame({"phi": store.energy_scores(run_id)})
    out["ood scores"] = store.ood_scores(run_id)
    out["checkpoints"] = store.checkpoints(run_id)[["step"]]
    return out


def _clean(df: pd.DataFrame, table: str) -> pd.DataFrame:
    df = df.drop(columns=[c for c in UNCOMPARED if c in df.columns])
    by = [k for k in SORT_KEYS.get(table, []) if k in df.columns]
    return (df.sort_values(by) if by else df).reset_index(drop=True)


def _without_stops(source, run_id: int, a: pd.DataFrame, b: pd.DataFrame) -> tuple[pd.DataFrame, tuple[int, ...]]:
    """The stored run's checkpoint steps ``a`` without its stop checkpoints, and those steps. A stop
    (Ctrl-C, SIGTERM) writes a checkpoint at the update it stopped after, which a resume continues
    from: a step the rerun has no checkpoint at and a later training segment of the stored run
    started from. What the run computed is the same either way (a resume gives the rows of an
    uninterrupted run); only the schedule had one more checkpoint."""
    resumed_at = {int(seg["start_step"]) for seg in source.segments(run_id) if int(seg["idx"]) > 0}
    extra = set(a["step"].astype(int)) - set(b["step"].astype(int))
    stops = tuple(sorted(s for s in extra if s in resumed_at))
    if not stops:
        return a, ()
    return a[~a["step"].isin(stops)].reset_index(drop=True), stops


def _first_difference(a: pd.DataFrame, b: pd.DataFrame) -> str:
    if list(a.columns) != list(b.columns):
        return f"columns differ: {sorted(set(a.columns) ^ set(b.columns))}"
    if len(a) != len(b):
        return f"{len(a):,} rows stored, {len(b):,} rerun"
    for col in a.columns:
        x, y = a[col], b[col]
        same = (x.isna() & y.isna()) | (x == y)
        if not bool(same.all()):
            i = int(np.flatnonzero(~same.to_numpy())[0])
            shown = [v.item() if hasattr(v, "item") else v for v in (x.iloc[i], y.iloc[i])]
            return f"{col} differs in {int((~same).sum()):,} rows, first at row {i}: {shown[0]!r} stored, {shown[1]!r} rerun"
    return ""


def compare(source, run_id: int, target, rerun_id: int) -> list[Comparison]:
    """Every table of ``run_id`` in ``source`` against ``rerun_id`` in ``target``."""
    name = source.get_run(run_id)["name"]
    a_all, b_all = _tables(source, run_id), _tables(target, rerun_id)
    out = []
    for table, a in a_all.items():
        a, b = _clean(a, table), _clean(b_all[table], table)
        stops: tuple[int, ...] = ()
        if table == "checkpoints":
            a, stops = _without_stops(source, run_id, a, b)
        # columns the stored run never filled: its database predates them
        unfilled = [c for c in a.columns if len(a) and a[c].isna().all() and c in b.columns and not b[c].isna().all()]
        a, b = a.drop(columns=unfilled), b.drop(columns=unfilled)
        detail = _first_difference(a, b)
        note = f"not compared (not recorded in the stored run): {', '.join(unfilled)}" if unfilled else ""
        if stops and not detail:
            note = (f"{len(a)} scheduled ones compared; also a stop checkpoint at step "
                    f"{', '.join(f'{s:,}' for s in stops)} (stopped and resumed there)")
        out.append(Comparison(name, table, len(a), len(b), detail == "", detail or note, stops))
    return out


# ---------------------------------------------------------------- across platforms

@dataclass
class Expectation:
    """Whether a rerun here should give the stored rows bit for bit, and why not."""

    bit_identical: bool
    reasons: list[str]  # one line per stored segment that ran elsewhere (or was never recorded)
    hint: str = ""      # how to force the stored kernels here, where only the kernel level differs


def _chain(source, run_id: int) -> list[dict]:
    info = source.get_run(run_id)
    teacher = info.get("teacher_run_id")
    return [info] + (_chain(source, int(teacher)) if teacher is not None else [])


def expectation(source, run_id: int, device: str = "cpu") -> Expectation:
    """Compare the platform of every training segment of ``run_id`` and its teachers with this one."""
    here = numeric_platform(device)
    reasons, forced = [], set()
    for info in _chain(source, run_id):
        segments = source.segments(info["id"])
        if not segments:
            reasons.append(f"run {info['id']} ({info['name']}) recorded no platform (made before ebtl recorded "
                           f"one): bit identity only if it trained on a platform like this one")
        for seg in segments:
            diff = platform_differences(seg["platform"], {**here, "threads": seg["platform"].get("threads")})
            p = seg["platform"]
            if diff and all(d.split(":")[0] in ("cpu_capability", "kernel_variables") for d in diff):
                forced.add(tuple(sorted({"ATEN_CPU_CAPABILITY": str(p.get("cpu_capability")).lower(),
                                         **(p.get("kernel_variables") or {})}.items())))
            if diff:
                reasons.append(f"run {info['id']} ({info['name']}) segment {seg['idx']} (from step "
                               f"{seg['start_step']:,}) trained elsewhere: {'; '.join(diff)}")
    hint = ""
    if len(forced) == 1 and len(reasons) == sum(1 for r in reasons if "trained elsewhere" in r):
        hint = ("the stored runs differ from this platform in the kernel level only: "
                + " ".join(f"{k}={v}" for k, v in next(iter(forced))) + " ebtl reproduce ... forces it here "
                "(bit identity on a CPU of the same vendor that supports it)")
    return Expectation(not reasons, reasons, hint)


@dataclass
class Agreement:
    """How far a rerun on another platform agrees with the stored run."""

    run: str
    first_action_difference: int | None    # global step; None: every action equal (or no step rows)
    step_rows: int
    max_rel_difference: float | None        # largest relative float difference before it (phi, reward, ...)
    auc: float
    rerun_auc: float
    final_return: float
    rerun_final_return: float
    seed_spread: float | None               # std of AUC over the stored configuration's seeds (None: < 2)
    seeds: int
    structure_same: bool                    # the same rows exist (counts of steps, evaluations, checkpoints)

    def line(self) -> str:
        if self.step_rows == 0:
            actions = "no step rows recorded"
        elif self.first_action_difference is None:
            actions = f"every action of {self.step_rows:,} step rows equal"
        else:
            actions = f"actions equal up to global step {self.first_action_difference:,}"
        if self.max_rel_difference is not None:
            before = "" if self.first_action_difference is None else " before it"
            actions += f" (phi and reward{before} within {self.max_rel_difference:.1e} relative)"
        d_auc = self.rerun_auc - self.auc
        if self.seed_spread is None:
            spread = "no seed-to-seed spread to scale it (fewer than 2 finished seeds of this configuration here)"
        elif self.seed_spread == 0:
            spread = f"the configuration's {self.seeds} seeds have the same AUC (sd 0 over {self.seeds} seeds)"
        else:
            spread = (f"{abs(d_auc) / self.seed_spread:.2f} seed-to-seed standard deviations "
                      f"(sd {self.seed_spread:.3f} over {self.seeds} seeds)")
        return (f"{actions}; AUC {self.auc:.4f} stored, {self.rerun_auc:.4f} rerun ({d_auc:+.4f}: {spread}); "
                f"final return {self.final_return:.3f} stored, {self.rerun_final_return:.3f} rerun")


def _seed_spread(source, run_id: int) -> tuple[float | None, int]:
    from ebtl_core.analysis.metrics import curve_auc
    from ebtl_core.analysis.tables import config_key, config_of
    info = source.get_run(run_id)
    runs = source.list_runs(kind=info["kind"], status="finished")
    key = config_key(config_of(info))
    aucs = [curve_auc(source.evaluations(r["id"])) for r in runs.to_dict("records")
            if config_key(config_of(r)) == key]
    aucs = [a for a in aucs if a == a]
    return (float(np.std(aucs, ddof=1)) if len(aucs) >= 2 else None), len(aucs)


def agreement(source, run_id: int, target, rerun_id: int) -> Agreement:
    """How far ``rerun_id`` (trained here, on another platform) agrees with ``run_id``."""
    from ebtl_core.analysis.metrics import curve_auc, final_return
    a_all, b_all = _tables(source, run_id), _tables(target, rerun_id)
    a, b = _clean(a_all["steps"], "steps"), _clean(b_all["steps"], "steps")
    a_all["checkpoints"] = _without_stops(source, run_id, a_all["checkpoints"], b_all["checkpoints"])[0]
    structure = all(len(_clean(a_all[t], t)) == len(_clean(b_all[t], t)) for t in ("steps", "evaluations", "checkpoints"))
    first, max_rel = None, None
    if len(a) and len(a) == len(b):
        differs = a["action"].to_numpy() != b["action"].to_numpy()
        cut = int(np.argmax(differs)) if differs.any() else len(a)
        first = int(a["global_step"].iloc[cut]) if differs.any() else None
        rel = [0.0]
        for col in ("phi", "reward"):
            if col in a.columns:
                x = a[col].iloc[:cut].to_numpy(dtype=float)
                y = b[col].iloc[:cut].to_numpy(dtype=float)
                ok = ~(np.isnan(x) | np.isnan(y))
                if ok.any():
                    rel.append(float(np.max(np.abs(x[ok] - y[ok]) / np.maximum(np.abs(x[ok]), 1e-12))))
        max_rel = max(rel)
    spread, seeds = _seed_spread(source, run_id)
    ea, eb = a_all["evaluations"], b_all["evaluations"]
    return Agreement(source.get_run(run_id)["name"], first, len(a), max_rel, curve_auc(ea), curve_auc(eb),
                     final_return(ea), final_return(eb), spread, seeds, structure)
