"""Train a stored run again from the recipe it recorded (its teacher first, the same way) into another
database, and compare every row the two recorded: the check that the same recipe and seed give the
same numbers on this machine with this code (``ebtl reproduce RUN``).

What is compared: the step, episode, evaluation and metric rows, the teacher's energy scores and OOD
scores, and the checkpoint steps, ids and timestamps aside. A column the stored run never filled (a
database older than it) is left out and said; anything else must be equal, bit for bit.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import pandas as pd

from ebtl_core.errors import RunError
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
            return f"{col} differs in {int((~same).sum()):,} rows, first at row {i}: {x.iloc[i]!r} stored, {y.iloc[i]!r} rerun"
    return ""


def compare(source, run_id: int, target, rerun_id: int) -> list[Comparison]:
    """Every table of ``run_id`` in ``source`` against ``rerun_id`` in ``target``."""
    name = source.get_run(run_id)["name"]
    a_all, b_all = _tables(source, run_id), _tables(target, rerun_id)
    out = []
    for table, a in a_all.items():
        a, b = _clean(a, table), _clean(b_all[table], table)
        # columns the stored run never filled: its database predates them
        unfilled = [c for c in a.columns if len(a) and a[c].isna().all() and c in b.columns and not b[c].isna().all()]
        a, b = a.drop(columns=unfilled), b.drop(columns=unfilled)
        detail = _first_difference(a, b)
        note = f"not compared (not recorded in the stored run): {', '.join(unfilled)}" if unfilled else ""
        out.append(Comparison(name, table, len(a), len(b), detail == "", detail or note))
    return out
