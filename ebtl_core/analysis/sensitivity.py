"""Sensitivity of energy-based separation to the margins (m_in, m_out) (paper appendix D).

For every energy-regularised teacher: score its fixed OOD set (random-policy states of the target
env, rebuilt exactly as training built it) with its final network, split the scores by the ground
truth into "false OOD" (familiar states, where guidance should be issued) and "true OOD", and compute
four divergences between the two. Then, per metric, a one-way ANOVA and a Kruskal-Wallis test across
the (m_in, m_out) groups: a high p-value means the separation does not depend on the margins."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import torch
from scipy import stats

from ebtl_core.analysis.divergence import METRICS, divergences
from ebtl_core.energy import energy_score


def teacher_separation(store, run: dict, bins: int = 50) -> dict:
    """The four divergences between a teacher's false-OOD and true-OOD energy scores."""
    from ebtl_core.recipe import ood_env_config
    from ebtl_core.runner import OOD_SEED_OFFSET, build_net, random_policy_states, stored_recipe
    from ebtl_core.envs import make_env
    recipe = stored_recipe(run)
    states, familiar = random_policy_states(ood_env_config(recipe), recipe.energy.ood_episodes, recipe.seed + OOD_SEED_OFFSET)
    probe = make_env(recipe.env, seed=0, num_envs=1)
    net = build_net(recipe, probe.obs_shape, probe.num_actions)
    probe.close()
    ckpt = store.latest_checkpoint(run["id"])
    net.load_state_dict(torch.load(Path(ckpt["path"]), map_location="cpu", weights_only=False)["net"])
    with torch.no_grad():
        phi = energy_score(net.logits(torch.as_tensor(states)), recipe.energy.temperature).numpy()
    row = {"id": run["id"], "name": run["name"], "seed": run["seed"], "m_in": recipe.energy.m_in,
           "m_out": recipe.energy.m_out, "false_ood": int(familiar.sum()), "true_ood": int((~familiar).sum())}
    if familiar.any() and (~familiar).any():
        row.update(divergences(phi[familiar], phi[~familiar], bins))
    else:
        row.update({m: np.nan for m in METRICS})
    return row


def margin_tests(per_teacher: pd.DataFrame) -> pd.DataFrame:
    """Per metric: one-way ANOVA and Kruskal-Wallis p-values across (m_in, m_out) groups."""
    rows = []
    groups = list(per_teacher.groupby(["m_in", "m_out"]))
    for metric in METRICS:
        samples = [g[metric].dropna().to_numpy() for _, g in groups]
        samples = [s for s in samples if len(s)]
        row = {"metric": metric, "groups": len(samples)}
        if len(samples) >= 2 and all(len(s) >= 2 for s in samples):
            row["anova_p"] = float(stats.f_oneway(*samples).pvalue)
            row["kruskal_p"] = float(stats.kruskal(*samples).pvalue)
        else:
            row["anova_p"] = row["kruskal_p"] = np.nan
        rows.append(row)
    return pd.DataFrame(rows)
