"""Sensitivity of energy-based separation to the margins (m_in, m_out) (paper appendix D).

For every energy-regularised teacher: take the scores its final network gave its fixed OOD set
(random-policy states of the target env; training stores them with their ground-truth labels),
split them into "false OOD" (familiar states, where guidance should be issued) and "true OOD", and
compute four divergences between the two. Then, per metric, a one-way ANOVA and a Kruskal-Wallis test across
the (m_in, m_out) groups: a high p-value means the separation does not depend on the margins."""
from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import stats

from ebtl_core.analysis.config import flat_config
from ebtl_core.analysis.divergence import METRICS, divergences
from ebtl_core.analysis.tables import config_label, config_of, distinguishing_keys, short_names


class MissingScores(LookupError):
    """A teacher run without stored OOD scores (trained before ebtl stored them)."""


def teacher_separation(store, run: dict, bins: int = 50) -> dict:
    """The four divergences between a teacher's false-OOD and true-OOD energy scores."""
    ood = store.ood_scores(run["id"])
    if ood.empty:
        raise MissingScores(f"teacher run {run['id']} ({run['name']}) has no stored OOD-set scores (it was trained "
                            f"by an older ebtl, or did not finish); retrain it to include it")
    phi = ood["phi"].to_numpy(dtype=float)
    familiar = ood["familiar"].astype(bool).to_numpy()
    cfg = flat_config(run["recipe_text"])
    row = {"id": run["id"], "name": run["name"], "env": run["env"], "seed": run["seed"], "m_in": cfg["energy.m_in"],
           "m_out": cfg["energy.m_out"], "false_ood": int(familiar.sum()), "true_ood": int((~familiar).sum())}
    if familiar.any() and (~familiar).any():
        row.update(divergences(phi[familiar], phi[~familiar], bins))
    else:
        row.update({m: np.nan for m in METRICS})
    return row


#: what a margin test compares across (and so never a setting that keeps teachers apart)
_MARGINS = ("energy.m_in", "energy.m_out", "env.task", "env.variant")


def separations(store, teachers: list[dict], bins: int = 50) -> pd.DataFrame:
    """``teacher_separation`` of each teacher, with ``setting``: what else than the margins tells its
    configuration apart from the other teachers' (``weight=0.01``, ``steps=400000``; "" where nothing)."""
    per = pd.DataFrame([teacher_separation(store, t, bins) for t in teachers])
    configs = [config_of(t) for t in teachers]
    keys = distinguishing_keys(configs, _MARGINS)
    names = short_names(keys)
    per["setting"] = [config_label(c, keys, names) for c in configs]
    return per


def margin_tests(per_teacher: pd.DataFrame) -> pd.DataFrame:
    """Per env, setting and metric: one-way ANOVA and Kruskal-Wallis p-values across (m_in, m_out)
    groups. Teachers of different envs or settings (energy weight, budget, ...) are never pooled. A row
    that cannot be tested has NaN p-values and says why in `untested`."""
    rows = []
    by = [k for k in ("env", "setting") if k in per_teacher]
    for key, teachers in (per_teacher.groupby(by) if by else [((), per_teacher)]):
        key = dict(zip(by, key if isinstance(key, tuple) else (key,)))
        groups = list(teachers.groupby(["m_in", "m_out"]))
        for metric in METRICS:
            samples = [g[metric].dropna().to_numpy() for _, g in groups]
            samples = [s for s in samples if len(s)]
            row = key | {"metric": metric, "groups": len(samples), "teachers": int(sum(len(s) for s in samples))}
            if len(samples) >= 2 and all(len(s) >= 2 for s in samples):
                row["anova_p"] = float(stats.f_oneway(*samples).pvalue)
                row["kruskal_p"] = float(stats.kruskal(*samples).pvalue)
                row["untested"] = ""
            else:  # say why there is no p-value rather than print a bare NaN
                row["anova_p"] = row["kruskal_p"] = np.nan
                row["untested"] = ("one (m_in, m_out) group: nothing to compare" if len(samples) < 2
                                   else "a (m_in, m_out) group has fewer than 2 teachers")
            rows.append(row)
    return pd.DataFrame(rows)
