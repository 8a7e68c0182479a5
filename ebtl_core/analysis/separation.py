"""Whether a teacher's energy can tell familiar from unfamiliar target states, over training: the
label-free statistic every EBTL-family run records per update (``separation``: Ashman's D of a
two-mode fit to that rollout's teacher scores, ``ebtl_core/thresholds.py``) beside the ground truth
these envs give (the AUROC of phi, familiar vs unfamiliar, from the recorded steps), per window of
training. A user reads from it whether a gate on the energy can work before reading any return:
D >= 2 reads as two modes, and it is worth something only where the AUROC is far from 0.5."""
from __future__ import annotations

import numpy as np
import pandas as pd

from ebtl_core.analysis.stats import auroc
from ebtl_core.thresholds import separation

#: windows of training a run's steps and updates are cut into
WINDOWS = 20
#: the methods whose runs record ``separation`` (the EBTL family); runs of theirs recorded before the
#: metric existed get it recomputed from their recorded phi at this many evenly spaced updates (a fit
#: costs ~0.1 s at Overcooked's 9,600 states a rollout)
EBTL_FAMILY = ("aa", "ebtl", "ebtl_auto")
RECOMPUTED_UPDATES = 40


def recompute(global_step, phi, update_steps, updates: int = RECOMPUTED_UPDATES) -> pd.DataFrame:
    """The per-update ``separation`` a run would have recorded, from its recorded steps: Ashman's D of
    each rollout's teacher scores (the phi of its steps with global_step in [the previous update's
    step, the update's step), as the method saw them, float32) at ``updates`` evenly spaced updates of
    ``update_steps`` (every update's step, e.g. its ``guided_fraction`` metric's). Columns step, value;
    ``global_step`` ordered."""
    ends = np.sort(np.asarray(update_steps, dtype=float))
    if ends.size == 0:
        return pd.DataFrame({"step": [], "value": []})
    starts = np.concatenate([[0.0], ends[:-1]])
    pick = np.unique(np.linspace(0, ends.size - 1, min(updates, ends.size)).round().astype(int))
    step, phi = np.asarray(global_step), np.asarray(phi, dtype=np.float32)
    lo, hi = np.searchsorted(step, starts[pick], "left"), np.searchsorted(step, ends[pick], "left")
    return pd.DataFrame({"step": ends[pick], "value": [separation(phi[a:b]) for a, b in zip(lo, hi)]})


def over_training(global_step, phi, familiar, sep_steps, sep_values, total_steps: int,
                  windows: int = WINDOWS) -> pd.DataFrame:
    """One row per window (``windows`` equal spans of ``total_steps``): its end as a fraction of
    training, the AUROC of ``phi`` (familiar vs unfamiliar) over the steps in it, and the mean D of
    the updates that end in it (NaN where a side is empty / no update recorded one)."""
    edges = np.linspace(0, total_steps, windows + 1)
    step = np.asarray(global_step)
    phi, familiar = np.asarray(phi, dtype=float), np.asarray(familiar, dtype=bool)
    cut = np.searchsorted(step, edges)  # the steps come ordered by global_step
    s_steps, s_values = np.asarray(sep_steps, dtype=float), np.asarray(sep_values, dtype=float)
    which = np.clip(np.searchsorted(edges, s_steps, "left") - 1, 0, windows - 1)  # an update's step ends its rollout
    rows = []
    for w in range(windows):
        p, f = phi[cut[w]:cut[w + 1]], familiar[cut[w]:cut[w + 1]]
        d = s_values[(which == w) & ~np.isnan(s_values)]
        rows.append({"fraction": edges[w + 1] / total_steps, "auroc": auroc(p[f], p[~f]),
                     "separation": float(d.mean()) if d.size else float("nan")})
    return pd.DataFrame(rows)
