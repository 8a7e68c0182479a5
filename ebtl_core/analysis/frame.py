"""The one per-run table analysis reads: ``report compare``, ``report paper`` and its items, and the
computed columns of ``export`` / ``list runs --columns`` all start from :func:`run_frame`.

A row is one run: what it is (id, name, env, its env family, method, seed, teacher run, steps
reached), its threshold ``q`` and guidance decay, its results (AUC, final return and success of its
evaluations) and, with step records, its guidance rates. Every field is read one way:

* ``q``: the run's stored resolved quantile (``runs.quantile``, written by methods that gate on an
  energy threshold: EBTL's q, action advising's -1 = guidance in every state); None for methods
  without one. Never re-read from the recipe text.
* ``family``: the recipe's ``env.family`` (the env family the run was built from), never guessed
  from the env label.
* ``decay``: the method's own ``transfer.<method>.decay_fraction`` where its section has one.

Reads only the store (no torch, no env or network)."""
from __future__ import annotations

from typing import Sequence

import pandas as pd

from ebtl_core.analysis.config import flat_config
from ebtl_core.analysis.metrics import curve_auc, final_return, guidance_summary_of_counts

#: the metric a finished teacher records: its policy head's tanh saturation over its kept training
#: states (written by ``runner.Runner._finish_teacher``, which names it ``runner.HEAD_SATURATION`` too)
HEAD_SATURATION = "policy_head_saturation"
#: what a run's evaluations give
RESULTS = ("auc", "final_return", "final_success")
#: what a run's step counts give (``metrics.guidance_summary_of_counts``)
GUIDANCE = ("guided", "guided_fraction", "correct_rate", "incorrect_rate", "correct_of_steps", "incorrect_of_steps",
            "familiar_fraction")


def results_of_evaluations(evals: pd.DataFrame) -> dict[str, float]:
    """AUC, final return and final success (NaN where the env records no success) of one run."""
    success = evals.sort_values("step")["success_rate"] if not evals.empty else None
    has = success is not None and success.notna().any()
    return {"auc": curve_auc(evals), "final_return": final_return(evals),
            "final_success": float(success.iloc[-1]) if has else float("nan")}


def run_results(store, run_id: int, names: Sequence[str] = (*RESULTS, *GUIDANCE)) -> dict[str, float]:
    """The results ``names`` of one run, reading only what they need (evaluations, guidance counts)."""
    out: dict[str, float] = {}
    if set(RESULTS) & set(names):
        out.update(results_of_evaluations(store.evaluations(int(run_id))))
    if set(GUIDANCE) & set(names):
        g = guidance_summary_of_counts(store.guidance_counts(int(run_id)))
        out.update({k: g[k] for k in GUIDANCE})
    return {n: out[n] for n in names}


def _number(value):
    """A stored float field as a float, None where it is NULL."""
    return None if value is None or value != value else float(value)


def identity(run: dict, cfg: dict | None = None) -> dict:
    """The descriptive fields of one run's row (no results): see the module's docstring."""
    cfg = flat_config(run["recipe_text"]) if cfg is None else cfg
    method = run.get("method")
    teacher = run.get("teacher_run_id")
    return {"id": run["id"], "name": run["name"], "env": run["env"], "family": cfg.get("env.family"),
            "method": method, "seed": run["seed"], "teacher": teacher if pd.notna(teacher) else None,
            "steps": run["current_step"], "q": _number(run.get("quantile")),
            "decay": cfg.get(f"transfer.{method}.decay_fraction") if method else None}


def run_frame(store, runs: pd.DataFrame, guidance: bool = True) -> pd.DataFrame:
    """One row per run of ``runs`` (as ``Store.list_runs`` gives them), in their order: identity,
    ``RESULTS`` and, with ``guidance``, ``GUIDANCE`` (NaN for a run without guided step records)."""
    names = (*RESULTS, *GUIDANCE) if guidance else RESULTS
    rows = [{**identity(run), **run_results(store, int(run["id"]), names)} for run in runs.to_dict("records")]
    return pd.DataFrame(rows, columns=[*IDENTITY, *names])


#: the descriptive columns of a row, in order
IDENTITY = ("id", "name", "env", "family", "method", "seed", "teacher", "steps", "q", "decay")


def teacher_metric(store, teacher_id: int, name: str) -> float | None:
    """The last recorded value of a teacher's metric ``name`` (None: never recorded, e.g. a database
    written before the metric existed; NaN: recorded as not applicable)."""
    m = store.metrics(int(teacher_id), name)
    if m.empty:
        return None
    v = m.sort_values("step")["value"].iloc[-1]
    return float("nan") if v is None or v != v else float(v)
