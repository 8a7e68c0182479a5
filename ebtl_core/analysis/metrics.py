"""Learning-curve and guidance metrics of single runs, and their aggregation over seeds."""
from __future__ import annotations

import numpy as np
import pandas as pd


def curve_auc(evals: pd.DataFrame, horizon: int | None = None) -> float:
    """Area under the evaluation-return curve divided by its step span: the mean evaluation return
    over training (trapezoids between evaluations). 1.0 = perfect from the first step on MiniGrid."""
    if evals.empty:
        return float("nan")
    e = evals.sort_values("step")
    steps = e["step"].to_numpy(dtype=float)
    ret = e["mean_return"].to_numpy(dtype=float)
    if horizon is not None:
        keep = steps <= horizon
        steps, ret = steps[keep], ret[keep]
    if len(steps) < 2 or steps[-1] == steps[0]:
        return float(ret[-1]) if len(ret) else float("nan")
    return float(np.trapezoid(ret, steps) / (steps[-1] - steps[0]))


def final_return(evals: pd.DataFrame) -> float:
    """The last evaluation's mean return."""
    if evals.empty:
        return float("nan")
    return float(evals.sort_values("step")["mean_return"].iloc[-1])


def guidance_summary(steps: pd.DataFrame) -> dict[str, float]:
    """From step records (columns guided, familiar): :func:`guidance_summary_of_counts` of their counts.
    A missing guided / familiar value counts as False."""
    if steps.empty or "guided" not in steps:
        return guidance_summary_of_counts({"steps": len(steps), "recorded": 0})
    guided = steps["guided"].fillna(False).astype(bool).to_numpy()
    familiar = steps["familiar"].fillna(False).astype(bool).to_numpy()
    return guidance_summary_of_counts({
        "steps": len(guided), "recorded": int(steps["guided"].notna().sum()), "guided": int(guided.sum()),
        "correct": int((guided & familiar).sum()), "incorrect": int((guided & ~familiar).sum()),
        "familiar": int(familiar.sum())})


def guidance_summary_of_counts(counts: dict[str, int]) -> dict[str, float]:
    """How often the teacher acted, and in which states, from a run's step counts (``steps``, ``recorded``
    = steps with a guided value, ``guided``, ``correct`` = guided in familiar states, ``incorrect``,
    ``familiar``; :meth:`Store.guidance_counts` gives them without reading the rows).

    Over all steps: guided_fraction = guided / steps, correct_of_steps = correct / steps,
    incorrect_of_steps = incorrect / steps. Over teacher steps: correct_rate = correct / guided,
    incorrect_rate = 1 - correct_rate. All NaN when no step recorded a guided value."""
    nan = float("nan")
    n = int(counts["steps"])
    if n == 0 or not counts["recorded"]:
        return {"steps": n, "guided": 0, "guided_fraction": nan, "correct_rate": nan,
                "incorrect_rate": nan, "correct_of_steps": nan, "incorrect_of_steps": nan, "familiar_fraction": nan}
    n_guided, correct, incorrect = int(counts["guided"]), int(counts["correct"]), int(counts["incorrect"])
    return {
        "steps": n,
        "guided": n_guided,
        "guided_fraction": n_guided / n,
        "correct_rate": correct / n_guided if n_guided else nan,
        "incorrect_rate": incorrect / n_guided if n_guided else nan,
        "correct_of_steps": correct / n,
        "incorrect_of_steps": incorrect / n,
        "familiar_fraction": int(counts["familiar"]) / n,
    }


def aggregate(per_run: pd.DataFrame, by: list[str], values: list[str]) -> pd.DataFrame:
    """Mean, std (ddof=1) and count over seeds of ``values`` for each group of ``by``."""
    g = per_run.groupby(by, dropna=False)[values]
    mean, std = g.mean(), g.std(ddof=1)
    out = pd.concat({f"{v}_{stat}": frame[v] for v in values for stat, frame in (("mean", mean), ("std", std))}, axis=1)
    return out.join(g.size().rename("seeds")).reset_index()


def gate_rates(phi, familiar, tau: float) -> dict[str, float]:
    """How a threshold tau separates a run's target states (phi >= tau: in-distribution): the share of
    familiar and of unfamiliar states it lets through, the familiar share of those it lets through
    (its precision) and the familiar share of all (the base rate). NaN where a share has no states."""
    phi = np.asarray(phi, dtype=float)
    fam = np.asarray(familiar, dtype=bool)
    ind = phi >= tau

    def share(mask, of):
        return float(mask[of].mean()) if of.any() else float("nan")
    everything = np.ones(len(phi), dtype=bool)
    return {"familiar_in": share(ind, fam), "unfamiliar_in": share(ind, ~fam),
            "precision": share(fam, ind), "base_rate": share(fam, everything)}
