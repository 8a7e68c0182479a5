"""The report's teacher items and appendix tables: teachers over seeds (source success, AUROC on the
OOD set, the policy-head saturation they recorded), the margin-sensitivity test with its verdict, and
the checkpoints / horizons / transfer settings / hyperparameters tables, as the runs resolved them."""
from __future__ import annotations

import numpy as np
import pandas as pd

from ebtl_core.analysis import evalcurves, stats, verdicts
from ebtl_core.analysis.claims import p_cell
from ebtl_core.analysis.config import flat_config
from ebtl_core.analysis.figures import _legend_below, _panels, _save, _steps_axis
from ebtl_core.analysis.frame import HEAD_SATURATION, teacher_metric
from ebtl_core.analysis.page import INTERVALS, Section, _fmt_ci, _table
from ebtl_core.methods.registry import method_order


#: the PPO, env and network settings of the hyperparameter table (the appendix's)
HYPER_KEYS = ("ppo.lr", "ppo.gamma", "ppo.gae_lambda", "ppo.clip_epsilon", "ppo.vf_clip", "ppo.vf_coef", "ppo.entropy_coef",
              "ppo.batch_size", "ppo.minibatch_size", "ppo.epochs", "ppo.normalize_advantage", "env.num_envs", "model.arch")


def _values(values) -> str:
    """The distinct values of a setting across runs, as one cell."""
    return ", ".join(sorted({f"{v:g}" if isinstance(v, float) else str(v) for v in values}))


def _transfer_settings(store, transfers: pd.DataFrame) -> list[dict]:
    """Per env and method: the transfer settings as the runs resolved them: q (the runs' stored
    quantile), the method's own section ``transfer.<method>.*`` (delta0, decay, KSRL's weight, JSRL's h,
    ...), the energy score's temperature T, and the teachers' energy loss (lambda, margins)."""
    rows = []
    teacher_cfg = {int(t): flat_config(store.get_run(int(t))["recipe_text"]) for t in transfers["teacher_run_id"].dropna().unique()}
    for (env, method), g in transfers.groupby(["env", "method"], sort=False):
        cfgs = [flat_config(x) for x in g["recipe_text"]]
        own = sorted({k for c in cfgs for k in c if k.startswith(f"transfer.{method}.")})
        q = g["quantile"].dropna() if "quantile" in g else pd.Series(dtype=float)
        teachers = [teacher_cfg[int(t)] for t in g["teacher_run_id"].dropna().unique()]
        energy = "; ".join(sorted({f"lambda {c.get('energy.weight')}, margins ({c.get('energy.m_in')}, {c.get('energy.m_out')})"
                                   if c.get("energy.regularize") else "none" for c in teachers})) or "–"
        rows.append({"env": env, "method": method, "q (stored)": _values(q) or "–",
                     "method settings": "; ".join(f"{k.split('.', 2)[2]} {_values(c.get(k) for c in cfgs)}" for k in own) or "–",
                     "T (energy temperature)": _values(c.get("energy.temperature") for c in cfgs),
                     "teacher energy loss": energy, "runs": len(g)})
    rows.sort(key=lambda r: (r["env"], method_order(r["method"])))
    return rows


def item_tables(store, transfers: pd.DataFrame, teachers: pd.DataFrame, cmd) -> Section:
    sec = Section("tables", "Teacher checkpoints, transfer horizons, hyperparameters", "Appendix tables",
                  command=cmd(["report", "tables"]))
    rows_t = []
    for t in teachers.to_dict("records"):
        ck = store.checkpoints(t["id"])
        ev = store.evaluations(t["id"])
        last = ev.sort_values("step").iloc[-1] if not ev.empty else None
        rows_t.append({"teacher": t["name"], "env": t["env"], "seed": t["seed"], "training steps": f"{int(t['total_steps']):,}",
                       "final checkpoint step": f"{int(ck['step'].max()):,}" if not ck.empty else "–",
                       "final eval return": f"{last['mean_return']:.3f}" if last is not None else "–",
                       "energy-regularised": bool(flat_config(t["recipe_text"]).get("energy.regularize"))})
    body = "**Teachers**\n\n" + (_table(rows_t, list(rows_t[0])) if rows_t else "none\n")
    if not transfers.empty:   # a horizon is a transfer run's budget; a teacher's training steps are its own column
        horizons = transfers.groupby("env")["total_steps"].agg(lambda s: ", ".join(f"{v:,}" for v in sorted(set(s)))).reset_index()
        body += ("\n**Transfer horizons (env steps)**\n\n"
                 + _table(horizons.rename(columns={"total_steps": "steps"}).to_dict("records"), ["env", "steps"])
                 + "\n**Transfer settings (as the runs resolved them)**\n\n")
        settings = _transfer_settings(store, transfers)
        body += _table(settings, list(settings[0]))
    else:
        body += "\nNo transfer runs in these studies: no transfer horizon (the teachers' training steps are above).\n"
    hyper = []
    for env, g in pd.concat([transfers, teachers]).groupby("env"):
        cfgs = [flat_config(x) for x in g["recipe_text"]]
        hyper.append({"env": env, **{k.split(".")[-1]: ", ".join(sorted({str(c.get(k)) for c in cfgs})) for k in HYPER_KEYS}})
    sec.rows = rows_t
    sec.body = body + "\n**Hyperparameters (as the runs resolved them)**\n\n" + (_table(hyper, list(hyper[0])) if hyper else "")
    sec.runs = sorted(teachers["name"])
    return sec


def _teacher_curves(store, frame: pd.DataFrame, by: list[str], out_dir):
    """One panel per source env: each teacher configuration's evaluations of its family's headline key
    over training (mean over seeds, 95% t band): whether a teacher had plateaued where it stopped."""
    from ebtl_core.envs import family_record
    envs = sorted(frame["env"].unique())
    fig, axes = _panels(len(envs), 5.2, 3.4)
    palette = {}   # one colour per teacher configuration, the same in every panel
    for ax, env in zip(axes, envs):
        sub = frame[frame["env"] == env]
        record = family_record(sub["family"].iloc[0])
        key = record.headline_eval
        for keys, g in sub.groupby([k for k in by if k != "env"], sort=True):
            grid, ys = evalcurves.curves(store, g, key=key)
            mean, low, high = stats.curve_band(ys, method=INTERVALS, bounds=record.eval_bounds.get(key))
            label = ", ".join(f"{k} {v:,}" if k == "steps" else f"{k} {v}"
                              for k, v in zip([k for k in by if k != "env"], keys if isinstance(keys, tuple) else (keys,)))
            c = palette.setdefault(label, f"C{len(palette) % 10}")
            ax.plot(grid, mean, color=c, label=f"{label} ({len(ys)} seed{'s' * (len(ys) > 1)})")
            ax.fill_between(grid, low, high, alpha=0.12, color=c)
        ax.set_ylabel(record.eval_labels.get(key, key), fontsize=8)
        ax.set_title(f"{env}: the teachers on their source task", fontsize=8)
        _steps_axis(ax)
    _legend_below(fig, axes, ncol=1)
    return _save(fig, out_dir, "teachers")


def _network(cfg: dict) -> str:
    """The network a run built: ``model.arch``, with ``auto`` resolved to its env family's default."""
    from ebtl_core.envs import FAMILIES
    arch = cfg.get("model.arch", "auto")
    family = FAMILIES.get(cfg.get("env.family"))
    return family.default_arch if arch == "auto" and family is not None else arch


#: the policy-head saturation at which a teacher's policy head can (all but) no longer learn
COLLAPSED = 0.99


def _nan_if_none(value) -> float:
    return float("nan") if value is None else float(value)


def _head_saturation(store, teacher: dict) -> float | None:
    """The policy-head tanh saturation a teacher recorded when it finished (``HEAD_SATURATION``; NaN:
    its network has no tanh head), None where its database predates the metric ("not recorded"):
    analysis never rebuilds a network to measure it."""
    return teacher_metric(store, int(teacher["id"]), HEAD_SATURATION)


def item_teachers(store, teachers: pd.DataFrame, cmd, out_dir=None) -> Section:
    """Teachers over seeds: source-task success and how well their energy separates familiar from
    unfamiliar target states (AUROC on each teacher's labelled OOD set), per configuration."""
    sec = Section("teachers", "Teachers over seeds: source success and energy separation",
                  "Sec. 5 (teachers), claim C2", command=cmd(["report", "teachers"]))
    per = []
    for t in teachers.to_dict("records"):
        cfg = flat_config(t["recipe_text"])
        ev = store.evaluations(t["id"])
        ood = store.ood_scores(t["id"])
        if ev.empty:
            continue
        ev = ev.sort_values("step")
        succ = ev["success_rate"] if ev["success_rate"].notna().any() else None
        first = ev.loc[succ >= 0.9, "step"] if succ is not None else pd.Series(dtype=float)
        fam = ood["familiar"].astype(bool).to_numpy() if len(ood) else np.zeros(0, bool)
        phi = ood["phi"].to_numpy(float) if len(ood) else np.zeros(0)
        regularised = bool(cfg.get("energy.regularize"))
        saturation = _head_saturation(store, t)
        per.append({"id": int(t["id"]), "family": cfg.get("env.family"), "env": t["env"], "energy loss": (f"yes, lambda {cfg.get('energy.weight')}, margins "
                                                     f"({cfg.get('energy.m_in')}, {cfg.get('energy.m_out')})") if regularised else "no",
                    "steps": t["current_step"], "seed": t["seed"], "network": _network(cfg),
                    "final_success": float(succ.iloc[-1]) if succ is not None else float(ev["mean_return"].iloc[-1]),
                    "final_is_return": succ is None,  # an env without a success rate (Overcooked): its return
                    "first_09": float(first.iloc[0]) if len(first) else float("nan"),
                    "auroc": stats.auroc(phi[fam], phi[~fam]), "saturation": _nan_if_none(saturation), "saturation_recorded": saturation is not None})
    if not per:
        sec.missing = "needs finished teacher runs with evaluations"
        return sec
    frame = pd.DataFrame(per)
    rows = []
    # teachers of different networks are different configurations, not seeds of one
    by = ["env", "network", "energy loss", "steps"] if frame["network"].nunique() > 1 else ["env", "energy loss", "steps"]
    sec.verdicts = [v for v in (verdicts.separates(
        {", ".join(f"{k} {v}" for k, v in zip(by, keys) if k not in ("env", "steps")) or "teachers": g["auroc"].dropna().tolist()
         for keys, g in frame.groupby(by, sort=True)}, "teacher(s), on their OOD sets"),) if v]
    for keys, g in frame.groupby(by, sort=True):
        row = dict(zip(by, keys))
        row["steps"] = f"{int(row['steps']):,}"
        for col, label in (("final_success", "final source success"), ("auroc", "AUROC, OOD set")):
            share = col == "auroc" or not g["final_is_return"].any()   # a rate or AUROC: its mean lies in [0, 1]
            row[f"{label} [95% CI]"] = _fmt_ci(*stats.interval(g[col], "mean", method=INTERVALS,
                                                              bounds=stats.SHARE if share else None))
        if g["final_is_return"].all():  # not a rate: say so in the cell, the column is shared with MiniGrid
            row["final source success [95% CI]"] = f"return {row['final source success [95% CI]']}"
        if frame["saturation"].notna().any() or not frame["saturation_recorded"].all():
            # a network without a tanh head (towers) shows "–"; a teacher that predates the metric "not recorded"
            recorded = g["saturation_recorded"].astype(bool)
            measured = g.loc[recorded, "saturation"].dropna()
            if not recorded.any():
                row["policy-head tanh saturation [95% CI]"] = row["collapsed"] = "not recorded"
            else:
                row["policy-head tanh saturation [95% CI]"] = _fmt_ci(*stats.interval(measured, "mean", method=INTERVALS,
                                                                                      bounds=stats.SHARE))
                row["collapsed"] = f"{int((measured >= COLLAPSED).sum())}/{len(measured)}" if len(measured) else "–"
                if not recorded.all():
                    row["collapsed"] += f" ({int((~recorded).sum())} not recorded)"
        reached = g["first_09"].dropna()
        row["first eval >= 0.9 (median)"] = ("–" if g["final_is_return"].all() else   # no success rate to reach
                                             f"{reached.median():,.0f} ({len(reached)}/{len(g)} seeds)" if len(reached)
                                             else f"never (0/{len(g)})")
        row["seeds"] = len(g)
        rows.append(row)
    sec.rows, sec.body = rows, (_table(rows, list(rows[0])) +
                                "\nFinal source success: the last evaluation's success rate (episodes of the teacher alone "
                                "on its source task); 'return' where the env has no success rate (Overcooked: the "
                                "evaluation's mean return, 20 per correct delivery). AUROC: the probability that a familiar target state scores a higher phi "
                                "than an unfamiliar one, over the teacher's labelled random-policy target states "
                                "(`energy.ood_episodes`); mean over teacher seeds with its 95% t interval (the intervals of shares, "
                                "success, AUROC and saturation, cut at 0 and 1, where their means must lie). "
                                "Policy-head tanh saturation (networks with a tanh policy head): the share of its tanh "
                                "activations beyond 0.999 in magnitude over the training states the final checkpoint kept; "
                                f"collapsed: teachers at >= {COLLAPSED} of them, whose policy head can no longer learn "
                                "(a saturated tanh passes no gradient).\n")
    if out_dir is not None:
        sec.figures.append(_teacher_curves(store, frame, by, out_dir))
    sec.runs = sorted(teachers["name"])
    return sec


def _margin_aurocs(store, per: pd.DataFrame) -> dict[str, list[float]]:
    """Per (m_in, m_out) group (and setting) of ``per`` (``sensitivity.separations``): its teachers'
    OOD-set AUROCs (familiar vs unfamiliar)."""
    out: dict[str, list[float]] = {}
    for r in per.to_dict("records"):
        ood = store.ood_scores(int(r["id"]))
        fam = ood["familiar"].astype(bool).to_numpy()
        phi = ood["phi"].to_numpy(float)
        label = f"{r['env']} ({r['m_in']:g}, {r['m_out']:g})" + (f" {r['setting']}" if r.get("setting") else "")
        out.setdefault(label, []).append(stats.auroc(phi[fam], phi[~fam]))
    return out


#: per env family, the shipped studies that train energy teachers at two or more margin settings
MARGIN_STUDIES = {"minigrid": "studies/energy_margins.yaml`",
                  "overcooked": "studies/overcooked/simple_recipe_1to3_quarter_energy.yaml` and `..._energy_gap.yaml`"}


def item_sensitivity(store, teachers: pd.DataFrame, cmd) -> Section:
    from ebtl_core.analysis.sensitivity import MissingScores, margin_tests, separations
    sec = Section("sensitivity", "Sensitivity of the separation to the energy margins (m_in, m_out)",
                  "Appendix: sensitivity table", command=cmd(["report", "sensitivity"]))
    energy = [t for t in teachers.to_dict("records") if flat_config(t["recipe_text"]).get("energy.regularize")]
    try:
        per = separations(store, energy) if energy else pd.DataFrame()
    except MissingScores as exc:
        sec.missing = str(exc)
        return sec
    if per.empty or per.groupby("env").apply(lambda g: g[["m_in", "m_out"]].drop_duplicates().shape[0]).max() < 2:
        families = {flat_config(t).get("env.family") for t in teachers["recipe_text"]} if len(teachers) else set()
        sec.missing = ("needs energy-regularised teachers at two or more (m_in, m_out): `ebtl study run "
                       + MARGIN_STUDIES["overcooked" if "overcooked" in families else "minigrid"])
        return sec
    tests = margin_tests(per)
    several = tests["setting"].ne("").any()
    untested = tests[tests["untested"].ne("")].drop_duplicates(["env", "setting"])
    tests = tests[tests["untested"].eq("")]
    if tests.empty:
        sec.missing = "no setting has two or more (m_in, m_out) groups of two or more teachers each"
        return sec
    rows = [{"env": r["env"], **({"setting": r["setting"]} if several else {}), "metric": r["metric"], "groups": r["groups"],
             "teachers": r["teachers"], "ANOVA p": p_cell(r["anova_p"], 4), "Kruskal-Wallis p": p_cell(r["kruskal_p"], 4)}
            for r in tests.to_dict("records")]
    sec.rows, sec.body = rows, _table(rows, list(rows[0]))
    sec.verdicts = [verdicts.margins(tests, _margin_aurocs(store, per))]
    if not untested.empty:  # a setting the test cannot compare is named, not printed as NaN rows
        sec.body = sec.body.rstrip("\n") + "\n\nNot tested: " + "; ".join(
            f"{r['env']}{' ' + r['setting'] if r['setting'] else ''} ({r['untested']})" for r in untested.to_dict("records")) + ".\n"
    sec.runs = sorted(per["name"])
    return sec
