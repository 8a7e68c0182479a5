"""The paper's figures and tables, rebuilt from the database for a set of studies.

Each item of the paper is a builder that takes the selected runs and returns a ``Section``: its
markdown (tables with intervals and seed counts), its figures (PNG and PDF), the runs it used, the
command that rebuilds it alone, its verdicts on the paper's claims (``verdicts``), or, when the
studies cannot fill it, what to run. ``page.write_report`` turns the sections into ``report.md``
(figures beside it) and a self-contained ``index.html`` (figures embedded as data URIs: it needs no
network and no other file). The figures' shared pieces are ``figures.py``; the teacher items and the
appendix tables ``teacher_items.py``.

Definitions (docs/report.md says why):

* AUC: the mean evaluation return over training (trapezoids between evaluations, divided by the
  step span), one number per run.
* Relative transfer performance of a run: 100 x (AUC_run - AUC_none) / AUC_none, with AUC_none the
  no-transfer run of the same seed, same env and budget (the mean over no-transfer seeds when that
  seed has none); then aggregated over seeds.
* Guidance rates: over all steps, correct = teacher actions in familiar states / steps, incorrect =
  teacher actions in unfamiliar states / steps; over teacher steps, correct = those in familiar
  states / teacher actions.
* Every aggregate: mean and IQM over seeds with 95% t intervals (``INTERVALS``: Student's t over
  the seeds' standard error, the IQM's from its bootstrap; ``ebtl_core.analysis.stats``), and the
  seed count. Reports written before this used the percentile bootstrap.
* Two configurations compared by seed (a method and no transfer, transfer-grid): a paired
  permutation test's p-value; students of two teachers (regularisation): an unpaired one.
"""
from __future__ import annotations

import shlex
import textwrap
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from ebtl_core.analysis import auto_gate, claims, evalcurves, separation, setups, stats, verdicts
from ebtl_core.analysis.config import flat_config
from ebtl_core.analysis.divergence import divergences
from ebtl_core.analysis.figures import ENERGY_PARTS, _legend_below, _panel_title, _panels, _plt, _save, _steps_axis, _yerr, color, method_name
from ebtl_core.analysis.frame import GUIDANCE, run_frame
from ebtl_core.analysis.page import INTERVALS, P_PAIRED, Section, _fmt_ci, _table, paired_to_none, run_ref
from ebtl_core.analysis.page import _cell_text, provenance, study_summary, write_report  # noqa: F401 - the page, re-exported
from ebtl_core.analysis.tables import config_key, config_label, config_of, distinguishing_keys, short_names, value_bounds
from ebtl_core.analysis.teacher_items import item_sensitivity, item_tables, item_teachers
from ebtl_core.envs import family_record
from ebtl_core.methods.registry import method_order


#: configuration keys the paper's items have columns of their own for (or that the env column names)
_ITEM_KEYS = ("transfer.method", "transfer.ebtl.q", "train.steps", "teacher_run", "env.task", "env.variant")


def _variants(runs: pd.DataFrame) -> tuple[list[str], list[str]]:
    """Per run, what else tells its configuration apart from the others of the selection (``eval_actions=
    greedy``, ``freeze=[]``; "" where nothing does), and the same without method-specific keys: the
    setting that a run's no-transfer baseline must share. Per target env: every item is, so the keys that
    tell one setup from another (its layout, recipes, horizons) label no run of either."""
    configs = [config_of(r) for r in runs.to_dict("records")]
    variants, settings = [""] * len(configs), [""] * len(configs)
    for idx in runs.groupby("env", sort=False).indices.values():   # positions of each env's runs
        mine = [configs[i] for i in idx]
        vary = [k for k in distinguishing_keys(mine, _ITEM_KEYS) if not k.endswith(".decay_fraction")]
        names = short_names(vary)
        general = [k for k in vary if not k.startswith("transfer.")]
        for i, c in zip(idx, mine):
            variants[i], settings[i] = config_label(c, vary, names), config_label(c, general, names)
    return variants, settings


def _pooled_teachers(store, teacher_ids: set[int]) -> dict[int, tuple[int, str]]:
    """Teacher run id -> (the lowest id among the teachers whose configuration differs from its only in
    the seed, a label naming them and their seeds): students of those teachers pool as seeds of one row."""
    groups: dict[str, list[dict]] = {}   # config_of leaves out the seed, as report compare's pooling does
    for tid in sorted(teacher_ids):
        teacher = store.get_run(tid)
        groups.setdefault(config_key(config_of(teacher)), []).append(teacher)
    out = {}
    for members in groups.values():
        seeds = ", ".join(str(t["seed"]) for t in members)
        label = members[0]["name"] + (f" (teacher seeds {seeds})" if len(members) > 1 else "")
        out.update({int(t["id"]): (int(members[0]["id"]), label) for t in members})
    return out


def run_table(store, runs: pd.DataFrame, pool_teacher_seeds: bool = False) -> pd.DataFrame:
    """One row per transfer run: its configuration keys that matter to the paper, AUC, final
    return, guidance rates; ``variant`` for any other key that differs (never pooled across).
    ``teacher_label`` names the teacher; with ``pool_teacher_seeds`` a student's ``teacher`` is the
    first of the teachers that differ from its own only in the seed (a study whose student seed s has
    teacher seed s), so those students are seeds of one row."""
    rows = []
    ids = {int(t) for t in runs["teacher_run_id"].dropna()}
    teachers = (_pooled_teachers(store, ids) if pool_teacher_seeds       # teacher id -> (its row's id, label)
                else {t: (t, store.get_run(t)["name"]) for t in ids})
    variants, settings = _variants(runs)
    frame = run_frame(store, runs)   # the per-run fields, read one way (q: the run's stored quantile)
    for row, variant, setting in zip(frame.to_dict("records"), variants, settings):
        row = {**row, "variant": variant, "setting": setting}
        if row["method"] == "none":   # no teacher acts: no guidance figures (NaN, not 0)
            row.update({k: float("nan") for k in GUIDANCE})
        if row["teacher"] is not None:
            row["teacher"], row["teacher_label"] = teachers[int(row["teacher"])]
        rows.append(row)
    return pd.DataFrame(rows)


def _with_variant(table: pd.DataFrame, by: list[str]) -> list[str]:
    """``by`` and, where runs of the selection differ in more than the item's own keys, ``variant``."""
    return [*by, "variant"] if "variant" in table and table["variant"].ne("").any() else by


def _teacher_flags(store, teacher_ids) -> dict:
    """Teacher run id -> (name, energy-regularised?)."""
    out = {}
    for tid in pd.Series(teacher_ids).dropna().unique():
        t = store.get_run(int(tid))
        out[int(tid)] = (t["name"], bool(flat_config(t["recipe_text"]).get("energy.regularize")))
    return out


def _teacher_names(store, table: pd.DataFrame) -> dict:
    if "teacher_label" in table:   # run_table's (pooled teachers have a label of their own)
        return dict(zip(table["teacher"], table["teacher_label"]))
    return {tid: store.get_run(int(tid))["name"] for tid in table["teacher"].dropna().unique()}


def _with_none_baseline(table: pd.DataFrame) -> pd.DataFrame:
    """Add ``rtp`` (relative transfer performance, %) to every row from the no-transfer run of the
    same env, budget, teacher, setting and seed (the mean over no-transfer seeds where that seed is
    missing)."""
    table = table.copy()
    table["rtp"] = np.nan
    table["dauc"] = np.nan
    table["none_auc"] = np.nan
    for _, g in table.groupby(["env", "steps", "teacher", "setting"], dropna=False):
        none = g[g["method"] == "none"].groupby("seed")["auc"].mean()
        if none.empty:
            continue
        own = g["seed"].map(none)
        base = own.fillna(none.mean())
        table.loc[g.index, "rtp"] = 100.0 * (g["auc"] - base) / base.abs().where(base.abs() > 1e-9)
        table.loc[g.index, "dauc"] = g["auc"] - base   # the seed-paired AUC difference
        table.loc[g.index, "none_auc"] = own   # the same seed's no-transfer AUC (NaN: none of that seed)
    return table


def _key_cell(value):
    """A configuration key's table cell: "–" for NaN (a key that is not this method's)."""
    return "–" if isinstance(value, float) and value != value else value


def _summary_rows(table: pd.DataFrame, by: list[str], values: list[str], bounds: dict | None = None) -> list[dict]:
    summ = stats.summarize(table, by, values, method=INTERVALS, bounds=bounds)
    rows = []
    for r in summ.to_dict("records"):
        row = {k: _key_cell(r[k]) for k in by}
        for v in values:
            row[f"{v} mean [95% CI]"] = _fmt_ci(r[f"{v}_mean"], r[f"{v}_mean_low"], r[f"{v}_mean_high"])
            row[f"{v} IQM [95% CI]"] = _fmt_ci(r[f"{v}_iqm"], r[f"{v}_iqm_low"], r[f"{v}_iqm_high"])
        row["seeds"] = int(r["seeds"])
        rows.append(row)
    return rows


def _cmd(args: list[str]) -> str:
    return "ebtl " + " ".join(shlex.quote(a) for a in args)


# ---------------------------------------------------------------- the items

#: the shipped study that fills an item, per task (what a missing item says to run)
SHIPPED_STUDIES = {
    "alt_goal": {"grid": "alt_goal_grid", "main": "alt_goal_main", "regularisation": "alt_goal_main"},
    "locked_room": {"grid": "locked_room_q", "main": "locked_room_main", "regularisation": "locked_room_main"},
}


def _study_to_run(env: str, item: str, family: str | None = None) -> str:
    """`ebtl study run studies/<the shipped study for this env and item>.yaml` (Overcooked: its setups)."""
    for task, studies in SHIPPED_STUDIES.items():
        if f"-{task}-" in f"{env}-":
            return f"`ebtl study run studies/{studies[item]}.yaml`"
    return "`ebtl study run studies/overcooked/<setup>.yaml`" if family == "overcooked" else "a study with such runs"


def _family(table: pd.DataFrame, env: str) -> str | None:
    """The env family (the runs' stored ``env.family``) of ``env``'s runs."""
    if "family" not in table:   # a table of runs that never stored one
        return None
    fams = table.loc[table["env"] == env, "family"].dropna().unique()
    return str(fams[0]) if len(fams) else None


def _value_bounds(table: pd.DataFrame, env: str) -> dict[str, tuple[float, float]]:
    """``tables.value_bounds`` of ``env``'s runs (MiniGrid's return, AUC and final value: [0, 1])."""
    return value_bounds([_family(table, env)])


def _items(record) -> set[str]:
    """A family's report items as section ids (``transfer_grid`` and ``transfer-grid`` alike)."""
    return {item.replace("_", "-") for item in record.report_items}


#: where q = -1 (guidance in every state: no threshold) is drawn, left of the q axis's 0
EVERYWHERE_X = -0.2


def item_transfer_grid(store, table, env, out_dir, cmd) -> Section:
    sec = Section("transfer-grid", f"Relative transfer performance over q and decay — {env}", "Fig. 3a/4a (top)",
                  command=cmd(["report", "transfer-grid"]))
    t = _with_none_baseline(table[table["env"] == env])
    grid = t[t["q"].notna() & t["rtp"].notna()].copy()   # runs gated by a stored quantile (EBTL; AA: q = -1)
    if (t["method"] == "none").any() and t.loc[t["method"] == "none", "auc"].abs().max() <= 1e-9:
        sec.missing = ("the no-transfer runs never scored (AUC 0), so performance relative to them is undefined; "
                       "train longer (the paper's Locked Room budget is 1M steps)")
        return sec
    # one q is enough: a study that retrains one chosen cell on fresh seeds asks for exactly this number
    if grid.empty or (t["method"] == "none").sum() == 0:
        sec.missing = ("needs EBTL runs (or action advising: q = -1, guidance everywhere) and "
                       f"no-transfer runs of the same env and budget: {_study_to_run(env, 'grid')}")
        return sec
    grid["decay"] = grid["decay"].astype(float)
    names = _teacher_names(store, grid)
    grid["teacher"] = grid["teacher"].map(names)
    by = _with_variant(grid, ["teacher", "decay", "q"])
    rows = _summary_rows(grid, by, ["auc", "rtp", "dauc"], _value_bounds(table, env))
    for row, (_, g) in zip(rows, grid.groupby(by, dropna=False)):   # summarize's groups, in its order
        row.pop("dauc IQM [95% CI]")
        row["AUC − no transfer's, same seed, mean [95% CI]"] = row.pop("dauc mean [95% CI]")
        p = stats.permutation_p(g["none_auc"], g["auc"], paired=True)
        row[P_PAIRED] = claims.p_cell(p)
    lines = [k for k in by if k != "q"]
    sec.verdicts = [v for v in (verdicts.mountain(grid, lines), verdicts.beats_none(grid, lines)) if v]
    none_auc = t.loc[t["method"] == "none", "auc"]
    small = bool((none_auc < SMALL_BASELINE_AUC).any())   # a ratio over ~0 explodes: plot the paired difference
    value, ylabel = (("dauc", "AUC minus the same seed's no-transfer AUC") if small
                     else ("rtp", "relative transfer performance (%)"))
    summ = stats.summarize(grid, by, [value], method=INTERVALS)
    teachers = sorted(summ["teacher"].unique())
    fig, axes = _panels(len(teachers), 5.2, 3.6, sharey=True)
    everywhere = bool((summ["q"] < 0).any())
    for ax, teacher in zip(axes, teachers):
        for line, g in summ[summ["teacher"] == teacher].groupby([k for k in by if k not in ("teacher", "q")]):
            line = line if isinstance(line, tuple) else (line,)
            label = f"decays to 0 at {line[0]:.0%} of training" + (f", {line[1]}" if len(line) > 1 and line[1] else "")
            g = g.sort_values("q")
            num, every = g[g["q"] >= 0], g[g["q"] < 0]   # q = -1 is no threshold: its own marker, not on the q line
            if len(num):
                (drawn,) = ax.plot(num["q"], num[f"{value}_mean"], marker="o", label=label)
                c = drawn.get_color()
                if len(num) == 1:  # one q: a band over one point is invisible, so an error bar
                    ax.errorbar(num["q"], num[f"{value}_mean"], yerr=_yerr(num, value), fmt="none", capsize=4, color=c)
                else:
                    ax.fill_between(num["q"], num[f"{value}_mean_low"], num[f"{value}_mean_high"], alpha=0.15, color=c)
            else:
                c = None
            if len(every):
                ax.errorbar([EVERYWHERE_X] * len(every), every[f"{value}_mean"], yerr=_yerr(every, value), fmt="D",
                            mfc="white", capsize=4, color=c, label=None if len(num) else label)
        ax.axhline(0, color="k", lw=0.8)
        if everywhere:
            qs = sorted(q for q in summ["q"].unique() if q >= 0)
            ax.axvline(EVERYWHERE_X / 2, color="0.6", lw=0.8, ls=":")
            ax.set_xticks([EVERYWHERE_X, *qs], ["every\nstate", *[f"{q:g}" for q in qs]], fontsize=7)
        ax.set_xlabel("energy threshold q" + (" (left of the dotted line: q = -1, guidance in every state)" if everywhere else ""),
                      fontsize=8)
        ax.set_title(_panel_title(teacher), fontsize=9)
    axes[0].set_ylabel(ylabel)
    _legend_below(fig, axes)
    fig.suptitle(f"{env}: EBTL vs no transfer (mean, 95% CI; {int(summ['seeds'].min())}+ seeds per point)", fontsize=9)
    sec.figures.append(_save(fig, out_dir, f"transfer_grid_{env}"))
    sec.rows, sec.body = rows, _table(rows, list(rows[0])) + (
        f"\n{P_PAIRED}: AUC against the no-transfer run of the same seed, a two-sided paired permutation test "
        "(`scipy.stats.permutation_test`, seeds' pairs swapped, exact up to 9,999 arrangements); with n seeds "
        "it is at least 2 / 2^n (0.25 at 3 seeds, 0.0625 at 5).\n")
    if small:  # a ratio over a near-zero baseline explodes; say so
        sec.body += (f"\nNo transfer's AUC is below {SMALL_BASELINE_AUC} in {int((none_auc < SMALL_BASELINE_AUC).sum())} of "
                     f"{len(none_auc)} runs (lowest {none_auc.min():.4f}): relative performance divides by almost "
                     "nothing there and its mean is dominated by those seeds, so the figure shows the seed-paired AUC "
                     "difference instead; compare the AUC columns.\n")
    sec.runs = sorted(grid["name"]) + sorted(t.loc[t["method"] == "none", "name"])
    return sec


def item_guidance(store, table, env, out_dir, cmd) -> Section:
    sec = Section("guidance", f"Correct and incorrect guidance per q — {env}", "Fig. 3a/4a (bottom)",
                  command=cmd(["report", "guidance"]))
    t = table[(table["env"] == env) & table["q"].notna()].copy()   # runs gated by a stored quantile (AA: q = -1)
    if t.empty or "correct_of_steps" not in t:
        sec.missing = "needs EBTL or action-advising runs with step records (train.record_steps: true)"
        return sec
    t["teacher"] = t["teacher"].map(_teacher_names(store, t))
    values = ["correct_of_steps", "incorrect_of_steps", "correct_rate"]
    t["decay"] = t["decay"].astype(float)
    by = _with_variant(t, ["teacher", "q", "decay"])   # decay schedules (and other variants) are never pooled either
    bounds = _value_bounds(table, env)
    rows = _summary_rows(t, by, values, bounds)
    sec.verdicts = [v for v in (verdicts.correct_guidance(t, [k for k in by if k != "q"]),) if v]
    summ = stats.summarize(t, by, values, method=INTERVALS, bounds=bounds)
    several_decays = t["decay"].nunique() > 1
    if "variant" not in summ:
        summ = summ.assign(variant="")
    teachers = sorted(summ["teacher"].unique())
    bars = int(summ.groupby("teacher").size().max())
    crowded = bars > 10   # many bars: labels turned upright, panels wider
    fig, axes = _panels(len(teachers), max(5.2, 0.32 * bars + 1.5), 3.4 + (0.5 if crowded else 0), sharey=True)
    for ax, teacher in zip(axes, teachers):
        g = summ[summ["teacher"] == teacher].sort_values(["q", "decay", "variant"])
        x = np.arange(len(g))
        for off, (v, label, c) in zip((-0.2, 0.2), (("correct_of_steps", "correct (familiar states)", "#2ca02c"),
                                                     ("incorrect_of_steps", "incorrect (unfamiliar states)", "#d62728"))):
            ax.bar(x + off, g[f"{v}_mean"], 0.4, label=label, color=c, alpha=0.8, yerr=_yerr(g, v), capsize=2)
        ax.set_xticks(x, [("every" if q < 0 else f"{q:g}") + (f"{' ' if crowded else chr(10)}{d:.0%}" if several_decays else "")
                          + (f"{' ' if crowded else chr(10)}{v}" if v else "")
                          for q, d, v in zip(g["q"], g["decay"], g["variant"])], fontsize=7, rotation=90 if crowded else 0)
        ax.set_xlabel("energy threshold q (every: q = -1, guidance in every state)" + (" / decay schedule" if several_decays else ""),
                      fontsize=8)
        ax.set_title(_panel_title(teacher), fontsize=9)
    axes[0].set_ylabel("teacher actions / all steps")
    _legend_below(fig, axes)
    fig.suptitle(f"{env}: guidance issued (mean, 95% CI)", fontsize=9)
    sec.figures.append(_save(fig, out_dir, f"guidance_{env}"))
    sec.rows, sec.body = rows, _table(rows, list(rows[0]))
    sec.runs = sorted(t["name"])
    return sec


def _curve_axes(n_teachers: int, n_keys: int):
    """(fig, axes[teacher][key]): one evaluation key per teacher, at most 3 teachers a row; several keys,
    a row per teacher (at most 3 keys: the family's ``eval_labels``)."""
    if n_keys == 1:
        fig, flat = _panels(n_teachers, 5.4, 3.6)
        return fig, [[ax] for ax in flat]
    plt = _plt()
    fig, axes = plt.subplots(n_teachers, n_keys, figsize=(5.4 * n_keys, 3.6 * n_teachers), squeeze=False)
    return fig, [list(row) for row in axes]


def item_curves(store, table, runs, env, out_dir, cmd, family: str) -> Section:
    record = family_record(family)
    sec = Section("curves", f"Evaluation returns, EBTL vs baselines — {env}",
                  record.paper_figures.get("curves", "Fig. 3b/4b, 7"), command=cmd(["report", "curves"]))
    t = table[table["env"] == env]
    if sum(1 for _ in evalcurves.configurations(table, t)) < 2:   # an ablation of one method's setting counts
        sec.missing = (f"needs runs of two configurations (EBTL and a baseline, or one method in two settings): "
                       f"{_study_to_run(env, 'main', family)}")
        return sec
    keys = list(record.eval_labels.items())[:3]
    teachers = sorted(t["teacher"].dropna().unique()) or [None]
    names = _teacher_names(store, t)
    fig, axes = _curve_axes(len(teachers), len(keys))
    rows = []
    per_teacher: dict[str, pd.DataFrame] = {}   # the verdict's data: each teacher's configurations, labelled
    # one line style per configuration label over every teacher's panel (one legend serves them all)
    styles = {label: style for label, _, style, _ in evalcurves.configurations(table, t)}
    cut = _value_bounds(table, env)
    for ti, teacher in enumerate(teachers):
        tt = t if teacher is None else evalcurves.of_teacher(t, teacher)
        labelled = []
        for label, method, style, g in evalcurves.configurations(table, tt):   # never pooled across configurations
            sub = runs[runs["id"].isin(g["id"])]
            for ax, (key, ylabel) in zip(axes[ti], keys):
                grid, ys = evalcurves.curves(store, sub, key=key)
                mean, low, high = stats.curve_band(ys, method=INTERVALS, bounds=record.eval_bounds.get(key))
                ax.plot(grid, mean, **styles.get(label, style), markevery=max(1, len(grid) // 10), markersize=4,
                        label=f"{label} ({len(ys)} seeds)", color=color(method))
                ax.fill_between(grid, low, high, alpha=0.10, color=color(method))
                ax.set_ylabel(ylabel)
                _steps_axis(ax)
            one = _summary_rows(g.assign(configuration=label), ["configuration"], ["auc", "final_return"], cut)[0]
            one.update(paired_to_none(evalcurves.baseline(tt, g) if method != "none" else None, g))
            labelled.append(g.assign(configuration=label))
            if teacher is not None:
                one = {"teacher": names[teacher], **one}
            rows.append(one)
        per_teacher[f"teacher {names[teacher]}" if teacher is not None else "all runs"] = pd.concat(labelled)
        if teacher is not None:
            axes[ti][0].set_title(_panel_title(names[teacher]), fontsize=9)
        if len(keys) > 1:
            axes[ti][-1].legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)   # beside, not over
    if len(keys) == 1:   # teachers side by side: one legend under them all
        _legend_below(fig, [row[0] for row in axes])
    fig.suptitle(f"{env} (mean over seeds, 95% t band)", fontsize=9)
    sec.verdicts = [v for v in (verdicts.most_efficient(per_teacher, lambda c: c["configuration"].iloc[0],
                                                        ["method", "q", "decay", "variant"]),) if v]
    sec.figures.append(_save(fig, out_dir, f"curves_{env}"))
    sec.rows, sec.body = rows, _table(rows, list(rows[0]))
    sec.runs = sorted(t["name"])
    return sec


def item_energy(store, runs, env, out_dir, cmd, family: str | None = None,
                pooled: dict[int, tuple[int, str]] | None = None) -> Section:
    """One panel per teacher: its training-state scores (source) beside the target states its
    students visited, familiar and unfamiliar; per teacher, how well phi separates the two (AUROC
    over each student run's states, and over the teacher's labelled random-policy OOD set) and the
    source-target divergences. ``pooled`` (``_pooled_teachers``, with ``--pool-teacher-seeds``):
    the verdict reads the students of teachers that differ only in their seed as one group (a
    teacher's own scores set its phi scale, so the panels and rows stay per teacher)."""
    sec = Section("energy", f"Energy-score distributions, source vs target — {env}",
                  family_record(family).paper_figures.get("energy", "Fig. 3c/4c, 6"), command=cmd(["report", "energy"]))
    chosen = runs[(runs["env"] == env) & runs["teacher_run_id"].notna()]
    per_teacher: dict[int, dict] = {}
    for run in chosen.to_dict("records"):
        st = store.steps(run["id"], ["phi", "familiar"])
        if st.empty or st["phi"].isna().all():
            continue
        st = st.dropna(subset=["phi"])
        fam = st["familiar"].fillna(False).astype(bool).to_numpy()
        phi = st["phi"].to_numpy(float)
        entry = per_teacher.setdefault(int(run["teacher_run_id"]),
                                       {"phi": [], "fam": [], "auroc": [], "runs": [], "sep": [], "windows": [],
                                        "per_run": []})
        entry["phi"].append(phi); entry["fam"].append(fam); entry["runs"].append(run["name"])
        entry["auroc"].append(stats.auroc(phi[fam], phi[~fam]))
        sep = store.metrics(run["id"], "separation")  # EBTL-family runs: the label-free D per update
        recomputed = False
        if not sep["value"].notna().any() and run["method"] in separation.EBTL_FAMILY:   # recorded before the metric
            sep = separation.recompute(st["global_step"].to_numpy(), phi,
                                       store.metrics(run["id"], "guided_fraction")["step"])
            recomputed = bool(sep["value"].notna().any())
        entry["per_run"].append({"id": int(run["id"]), "method": run["method"], "auroc": entry["auroc"][-1],
                                 "separation": float(sep["value"].mean()) if sep["value"].notna().any() else float("nan"),
                                 "separation_recomputed": recomputed})
        if sep["value"].notna().any():
            entry["sep"].append(float(sep["value"].mean()))
            horizon = int(run.get("current_step") or 0) or int(st["global_step"].max()) + 1
            entry["windows"].append(separation.over_training(st["global_step"].to_numpy(), phi, fam, sep["step"],
                                                             sep["value"], horizon))
    teachers = {tid: e for tid, e in per_teacher.items() if len(store.energy_scores(tid))}
    if not teachers:
        sec.missing = "needs transfer runs with a teacher and step records (phi, familiar)"
        return sec
    flags = _teacher_flags(store, list(teachers))
    order = sorted(teachers, key=lambda tid: (flags[tid][1], flags[tid][0]))   # plain teachers first
    fig, axes = _panels(len(order), 5.2, 3.8)
    rows = []
    for ax, tid in zip(axes, order):
        e = teachers[tid]
        src = store.energy_scores(tid)
        phi, fam = np.concatenate(e["phi"]), np.concatenate(e["fam"])
        lo, hi = min(src.min(), phi.min()), max(src.max(), phi.max())
        bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 60)
        hists = {}
        for (part, data), (label, c) in zip((("source", src), ("familiar", phi[fam]), ("unfamiliar", phi[~fam])), ENERGY_PARTS):
            if len(data):
                hists[part] = (np.histogram(data, bins=bins, density=True)[0], len(data))
                ax.stairs(hists[part][0], bins, fill=True, alpha=0.25, color=c)
                ax.stairs(hists[part][0], bins, lw=1.4, color=c, label=f"{label} (n={len(data):,})")
        name, regularised = flags[tid]
        ax.set_title(textwrap.fill(f"{name} ({'energy-regularised' if regularised else 'plain'} teacher), {len(e['runs'])} runs", 60),
                     fontsize=8)
        ax.set_xlabel("energy score phi(s) = T logsumexp(f(s)/T) under the teacher")
        ax.set_ylabel("density")
        ax.legend(fontsize=6)
        point, low, high = stats.interval(e["auroc"], "mean", method=INTERVALS, bounds=stats.SHARE)
        ood = store.ood_scores(tid)
        ood_fam = ood["familiar"].astype(bool).to_numpy() if len(ood) else np.zeros(0, bool)
        ood_auc = stats.auroc(ood["phi"].to_numpy(float)[ood_fam], ood["phi"].to_numpy(float)[~ood_fam]) if len(ood) else float("nan")
        d_all = divergences(src, phi)
        d_fam = divergences(src, phi[fam]) if fam.any() else None
        d_unf = divergences(src, phi[~fam]) if (~fam).any() else None
        # the familiar target states' mean phi against the source's, in source SDs (C7's "systematic decrease")
        shift = float((phi[fam].mean() - src.mean()) / src.std()) if fam.any() and len(src) > 1 and src.std() > 0 else float("nan")
        sec.data[tid] = {"name": name, "regularised": regularised, "edges": bins, "hists": hists, "per_run": e["per_run"],
                         "familiar_shift": shift,
                         "kl": {"target": d_all["kullback_leibler"],
                                                     "familiar": d_fam["kullback_leibler"] if d_fam else float("nan"),
                                                     "unfamiliar": d_unf["kullback_leibler"] if d_unf else float("nan")}}
        rows.append({"teacher": name, "energy loss": "yes" if regularised else "no",
                     "AUROC, students' states [95% CI]": _fmt_ci(point, low, high),
                     "runs": len(e["runs"]),
                     "AUROC, OOD set": "–" if ood_auc != ood_auc else f"{ood_auc:.3f}",
                     "separation D, label-free [95% CI]": _fmt_ci(*stats.interval(e["sep"], "mean", method=INTERVALS))
                     + f" ({len(e['sep'])} runs)" if e["sep"] else "–",
                     "KL(source || target)": f"{d_all['kullback_leibler']:.3f}",
                     "KL(source || familiar)": "–" if d_fam is None else f"{d_fam['kullback_leibler']:.3f}",
                     "KL(source || unfamiliar)": "–" if d_unf is None else f"{d_unf['kullback_leibler']:.3f}",
                     "states": f"{len(phi):,}"})
    groups: dict[str, list[float]] = {}
    for tid in order:
        groups.setdefault(f"teacher {pooled[tid][1] if pooled else flags[tid][0]}", []).extend(teachers[tid]["auroc"])
    sec.verdicts = [v for v in (verdicts.separates(groups, "student run(s)' states"),) if v]
    fig.suptitle(f"{env}: energy scores under each teacher", fontsize=9)
    sec.figures.append(_save(fig, out_dir, f"energy_{env}"))
    with_sep = [tid for tid in order if teachers[tid]["windows"]]
    if with_sep:
        sec.figures.append(_separation_figure(with_sep, teachers, flags, env, out_dir))
    sec.rows = rows
    sec.body = (_table(rows, list(rows[0])) +
                "\nAUROC: the probability that a familiar state scores a higher phi than an unfamiliar one (ties "
                "half; 0.5 = no separation, 1 = perfect), per student run over the target states it visited "
                "(the teacher's phi and the env's familiar label of every recorded step), then the mean over "
                "runs with its 95% t interval; 'OOD set': the same over the teacher's stored "
                "random-policy target states (`energy.ood_episodes`). KL estimator: both samples binned on a "
                "shared 50-bin histogram over their joint range, empty bins smoothed by 1e-10 "
                "(`ebtl_core/analysis/divergence.py`). Separation D: the label-free statistic every EBTL-family "
                "run records per update (Ashman's D of a two-mode fit to the teacher's scores of that rollout's "
                "states; D >= 2 reads as two modes, docs/algorithm.md), each run's mean over its updates, then "
                "over runs; the second figure sets it beside the AUROC per twentieth of training, so whether a "
                "gate on the energy can work shows before any return does." + _recomputed_text(teachers) + "\n")
    sec.runs = sorted(n for e in teachers.values() for n in e["runs"])
    return sec


def _recomputed_text(teachers: dict) -> str:
    """Which runs' D the page recomputed (recorded before the metric existed), and how."""
    names = sorted(n for e in teachers.values() for n, r in zip(e["runs"], e["per_run"]) if r["separation_recomputed"])
    if not names:
        return ""
    return (f" The D of {len(names)} run(s) recorded before the metric existed ({', '.join(names)}) is recomputed "
            f"from their recorded phi, the same fit per rollout, at {separation.RECOMPUTED_UPDATES} evenly spaced "
            "updates of each.")


def _separation_figure(order, teachers, flags, env, out_dir) -> Path:
    """Per teacher: the label-free D (mean over its students' runs, per window of training) beside the
    ground-truth AUROC of the same states."""
    fig, axes = _panels(len(order), 5.2, 3.4)
    for ax, tid in zip(axes, order):
        w = pd.concat(teachers[tid]["windows"]).groupby("fraction", as_index=False).mean()
        d = w.dropna(subset=["separation"])  # windows without an update that scored states: no point
        ax.plot(d["fraction"], d["separation"], marker="o", ms=3, color="#2ca02c", label="separation D (label-free)")
        ax.axhline(2.0, color="#2ca02c", ls=":", lw=1)
        ax.set_ylim(0, max(3.0, float(d["separation"].max()) * 1.1))
        ax.set_xlabel("fraction of training")
        ax.set_ylabel("Ashman's D", color="#2ca02c")
        right = ax.twinx()
        right.plot(w["fraction"], w["auroc"], marker="s", ms=3, color="#d62728", label="AUROC (familiar labels)")
        right.axhline(0.5, color="#d62728", ls=":", lw=1)
        right.axhline(verdicts.CLEAR_AUROC, color="#d62728", ls="--", lw=0.8)   # C2's reference
        right.set_ylim(0, 1)
        right.set_ylabel("AUROC of phi", color="#d62728")
        name, regularised = flags[tid]
        ax.set_title(textwrap.fill(f"{name} ({'energy-regularised' if regularised else 'plain'} teacher), "
                                   f"{len(teachers[tid]['windows'])} runs", 60), fontsize=8)
        lines = ax.get_legend_handles_labels(), right.get_legend_handles_labels()
        ax.legend(lines[0][0] + lines[1][0], lines[0][1] + lines[1][1], fontsize=6, loc="lower right")
    fig.suptitle(f"{env}: can the energy tell familiar from unfamiliar states? (dotted: D = 2, AUROC = 0.5; "
                 f"dashed: AUROC = {verdicts.CLEAR_AUROC:g}, C2's bar)",
                 fontsize=9)
    return _save(fig, out_dir, f"separation_{env}")


def item_regularisation(store, table, env, out_dir, cmd) -> Section:
    """Students of energy-regularised vs plain teachers, one row per (configuration, teacher): students
    of two energy teachers with other energy settings (or other teacher runs) are never pooled."""
    sec = Section("regularisation", f"With vs without energy regularisation — {env}", "Fig. 5a",
                  command=cmd(["report", "regularisation"]))
    t = table[(table["env"] == env) & table["teacher"].notna()]
    flags = _teacher_flags(store, t["teacher"])
    if len({reg for _, reg in flags.values()}) < 2:
        sec.missing = f"needs students of a plain and of an energy-regularised teacher: {_study_to_run(env, 'regularisation')}"
        return sec
    names = _teacher_names(store, t)
    t = t.assign(regularised=t["teacher"].map(lambda x: flags[int(x)][1]), decay=t["decay"].astype(float),
                 teacher=t["teacher"].map(names))
    # EBTL's q / decay variants stay apart, and so does every teacher (its energy settings, its run)
    by = _with_variant(t, ["method", "q", "decay"]) + ["teacher", "regularised"]
    cut = _value_bounds(table, env)
    rows = _summary_rows(t, by, ["auc"], cut)
    sec.verdicts = [v for v in (verdicts.regularisation(t, [k for k in by if k not in ("teacher", "regularised")]),) if v]
    summ = stats.summarize(t, by, ["auc"], method=INTERVALS, bounds=cut)
    if "variant" not in summ:
        summ = summ.assign(variant="")
    # the paper's Fig. 5a: learning curves with (solid) vs without (dashed) energy regularisation, one panel
    # per configuration that asks its teacher (no transfer does not), one line per teacher
    teachers = sorted(set(t["teacher"]), key=lambda n: (bool(t.loc[t["teacher"] == n, "regularised"].iloc[0]), n))
    asks = t[t["method"] != "none"]
    keys = [k for k in by if k not in ("teacher", "regularised")]
    configs = sorted(asks.groupby(keys, dropna=False), key=lambda kv: (method_order(kv[0][0]), str(kv[0][1:])))
    fig, axes = _panels(len(configs), 4.6, 3.2, sharey=True)
    palette = {n: f"C{i % 10}" for i, n in enumerate(teachers)}
    for ax, (key, g) in zip(axes, configs):
        m, q, v = key[0], key[1], (key[3] if len(key) > 3 else "")
        for teacher, runs_of in g.groupby("teacher", sort=False):
            reg = bool(runs_of["regularised"].iloc[0])
            grid_x, ys = evalcurves.curves(store, runs_of)
            mean, low, high = stats.curve_band(ys, method=INTERVALS, bounds=cut.get("mean_return"))
            ax.plot(grid_x, mean, ls="-" if reg else "--", color=palette[teacher],
                    label=f"{teacher} ({'energy-regularised' if reg else 'plain'})")
            ax.fill_between(grid_x, low, high, alpha=0.08, color=palette[teacher])
        title = method_name(m) + evalcurves.q_text(t, m, q, " ") + (f", decay {key[2]:.0%}" if key[2] == key[2] and t["decay"].nunique() > 1 else "")
        ax.set_title(textwrap.fill(title + (f", {v}" if v else ""), 50), fontsize=8)
        _steps_axis(ax)
    axes[0].set_ylabel("evaluation return")
    _legend_below(fig, axes, ncol=min(len(teachers), 3))
    fig.suptitle(f"{env}: solid = students of an energy-regularised teacher, dashed = of a plain one (mean, 95% t band)",
                 fontsize=9)
    sec.figures.append(_save(fig, out_dir, f"regularisation_{env}"))
    sec.rows, sec.body = rows, _table(rows, list(rows[0])) + _regularisation_differences(t, by)
    sec.runs = sorted(t["name"])
    return sec


def _regularisation_differences(t: pd.DataFrame, by: list[str]) -> str:
    """Per configuration, for each pair of a plain and an energy-regularised teacher with students of
    it: AUC with the energy teacher minus AUC with the plain one, its 95% Welch t interval
    (``stats.difference_interval``) and an unpaired permutation test's p-value."""
    keys = [k for k in by if k not in ("regularised", "teacher")]
    rows = []
    # no transfer never asks its teacher: its runs stand beside each teacher alike, a difference of 0 by construction
    for key, g in t[t["method"] != "none"].groupby(keys, dropna=False, sort=True):
        regularised = g["regularised"].astype(bool)
        for plain_teacher, plain in g[~regularised].groupby("teacher", sort=True):
            for energy_teacher, energy in g[regularised].groupby("teacher", sort=True):
                row = {k: _key_cell(v) for k, v in zip(keys, key)}
                row["plain teacher"], row["energy teacher"] = plain_teacher, energy_teacher
                row["AUC energy − plain, mean [95% CI]"] = _fmt_ci(*stats.difference_interval(
                    plain["auc"], energy["auc"], "mean", method=INTERVALS))
                p = stats.permutation_p(plain["auc"], energy["auc"], paired=False)
                row["p (permutation)"] = claims.p_cell(p)
                row["seeds plain / energy"] = f"{len(plain)} / {len(energy)}"
                rows.append(row)
    if not rows:
        return ("\nNo configuration that asks its teacher ran with both a plain and an energy-regularised teacher "
                "here, so there is no difference to test (the claim C4 is not tested by these studies).\n")
    return ("\nThe difference per configuration and pair of teachers (each teacher's students on their own: "
            "Welch's t interval, and a two-sided permutation test of the students' labels; an interval that "
            "excludes 0 says the energy-regularised teacher changed that method's AUC):\n\n"
            + _table(rows, list(rows[0])))


def _one_run_quantiles(store, run: dict) -> claims.Verdict:
    """The heatmap's claim (C2, as a picture): one run's familiar and unfamiliar states' mean energy
    quantile; one run has no interval over runs, so it tests nothing (the energy item does)."""
    from ebtl_core.analysis.heatmap import energy_quantiles
    st = store.steps(int(run["id"]), ["phi", "familiar"]).dropna(subset=["phi"])
    quantile = energy_quantiles(st["phi"].to_numpy(float), store.energy_scores(int(run["teacher_run_id"])))
    fam = st["familiar"].fillna(False).astype(bool).to_numpy()
    mean = {k: float(np.mean(quantile[m])) if m.any() else float("nan") for k, m in (("familiar", fam), ("unfamiliar", ~fam))}
    return claims.Verdict("C2", f"run {run['name']}: mean energy quantile {mean['familiar']:.3f} over its familiar states, "
                                f"{mean['unfamiliar']:.3f} over its unfamiliar ones ({len(st):,} states).",
                          "not tested", "one run's picture: no interval over runs; the energy-score item tests the "
                                        "separation over every run")


def item_heatmap(store, runs, env, out_dir, cmd) -> Section:
    sec = Section("heatmap", f"Energy quantile per cell — {env}", "Fig. 5b", command=cmd(["report", "heatmap"]))
    from ebtl_core.analysis.heatmap import heatmap_for_run
    chosen = runs[(runs["env"] == env) & (runs["quantile"] >= 0)]   # gated by an energy threshold (q >= 0)
    for run in chosen.to_dict("records"):
        try:
            sec.figures.append(heatmap_for_run(store, run["id"], out_dir / f"heatmap_{env}.png", layout=True))
            heatmap_for_run(store, run["id"], out_dir / f"heatmap_{env}.pdf")
            sec.runs = [run["name"]]
            sec.body = (f"Average energy quantile (under the teacher, relative to its own training states) of the "
                        f"states of run {run['name']}, per agent cell.\n")
            sec.verdicts = [_one_run_quantiles(store, run)]
            return sec
        except ValueError as exc:
            sec.missing = str(exc)
    sec.missing = sec.missing or "needs an EBTL run with step records"
    return sec
#: below this no-transfer AUC, relative transfer performance (a ratio over it) is flagged as unstable
SMALL_BASELINE_AUC = 0.05


def item_envs(pictures: list[tuple[str, np.ndarray]], out_dir: Path) -> Section:
    """The paper's Fig. 2: a picture of every env of the report (``ebtl_core.render.env_pictures``: the
    env's own renderer after its first reset), at most ``MAX_COLS`` a row."""
    sec = Section("envs", "The environments: source and target tasks", "Fig. 2",
                  command="ebtl env show " + (pictures[0][0] if pictures else "NAME"))
    if not pictures:
        sec.missing = "no env of these runs renders a picture"
        return sec
    fig, axes = _panels(len(pictures), 3.4, 3.6)
    for ax, (label, rgb) in zip(axes, pictures):
        ax.imshow(rgb, interpolation="nearest")
        ax.set_title(label, fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    sec.figures.append(_save(fig, out_dir, "envs"))
    sec.body = ("Each env after its first reset (seed 0), drawn by its own renderer; `ebtl env show NAME` prints "
                "its text picture with a legend.\n")
    return sec


def _network_boxes(rows: list[dict]) -> dict[str, list[tuple[str, str, int]]]:
    """A network's layers (``render.network_layers``) as the boxes its figure draws, per part: an
    activation or a flatten joins the layer before it; (text, output shape, parameters)."""
    boxes: dict[str, list[tuple[str, str, int]]] = {}
    for r in rows:
        shape = "x".join(map(str, r["shape"]))
        part = boxes.setdefault(r["part"], [])
        if part and r["params"] == 0 and r["layer"] in ("ReLU", "Tanh", "flatten"):
            text, _, params = part[-1]
            part[-1] = (f"{text}, {r['layer']}", shape, params)
        else:
            part.append((r["layer"], shape, r["params"]))
    return boxes


def item_networks(networks: list[tuple[str, list[dict]]], out_dir: Path, command: str) -> Section:
    """The paper's appendix Fig. 8: every network of the report's runs as a block diagram (the trunk
    both heads read, then the policy and value heads side by side; towers keep their whole conv stack in
    each head) and a table of its layers, output shapes and parameters."""
    sec = Section("networks", "The networks: trunk and heads", "Appendix Fig. 8", command=command)
    if not networks:
        sec.missing = "no network of these runs could be built from its recipe"
        return sec
    drawn = [(label, _network_boxes(rows)) for label, rows in networks]
    depth = max(len(b.get("input", [])) + len(b.get("trunk", [])) + max(len(b.get("policy head", [])), len(b.get("value head", [])))
                for _, b in drawn)
    fig, axes = _panels(len(drawn), 5.0, 0.55 * depth + 0.9)
    for ax, (label, b) in zip(axes, drawn):
        ax.set_xlim(0, 1)
        ax.set_ylim(depth - 0.4, -0.6)
        ax.axis("off")
        ax.set_title(textwrap.fill(label, 60), fontsize=8)

        def column(items, x, y0, colour):
            for i, (text, shape, params) in enumerate(items):
                ax.text(x, y0 + i, f"{text}\n→ {shape}" + (f"  ({params:,} p.)" if params else ""), ha="center",
                        va="center", fontsize=6.5, bbox=dict(boxstyle="round,pad=0.3", fc=colour, ec="#888"))
                if i:
                    ax.annotate("", xy=(x, y0 + i - 0.32), xytext=(x, y0 + i - 0.68), arrowprops=dict(arrowstyle="->", lw=0.7))
        stem = [*b.get("input", []), *b.get("trunk", [])]
        column(stem, 0.5, 0, "#eef2f7")
        for x, part, colour in ((0.27, "policy head", "#eaf5ea"), (0.73, "value head", "#f7eeee")):
            column(b.get(part, []), x, len(stem), colour)
            ax.annotate("", xy=(x, len(stem) - 0.32), xytext=(0.5, len(stem) - 0.68), arrowprops=dict(arrowstyle="->", lw=0.7))
            ax.text(x, depth - 0.45, part, ha="center", va="bottom", fontsize=7, style="italic")
    sec.figures.append(_save(fig, out_dir, "networks"))
    body = []
    for label, b in drawn:
        rows = [{"part": part, "layer": text, "output": shape, "parameters": f"{params:,}"}
                for part, items in b.items() for text, shape, params in items]
        body.append(f"**{label}**\n\n" + _table(rows, ["part", "layer", "output", "parameters"]))
    sec.body = ("Each network as one forward pass of an observation runs it (built from the runs' recipes; "
                "`model.arch` names it). Fine-tuning copies the teacher's whole network and, where "
                "`transfer.finetune.freeze_trunk` is true (the default), freezes its trunk (for `towers`: both "
                "towers' convolutions).\n\n" + "\n".join(body))
    return sec


# ---------------------------------------------------------------- the report

def build_report(store, runs: pd.DataFrame, out: Path, study_args: list[str],
                 pool_teacher_seeds: bool = False, on_progress: Callable[[str], None] | None = None,
                 db: str | None = None, pictures: list[tuple[str, np.ndarray]] | None = None,
                 networks: list[tuple[str, list[dict]]] | None = None) -> list[Section]:
    """Every paper item the selected runs can fill (per target env), in the paper's order; first, with
    ``pictures`` (env label, RGB array), the environments (Fig. 2), and with ``networks``
    (``render.network_layers``) the networks (appendix Fig. 8).
    ``pool_teacher_seeds``: see ``run_table`` (the energy and heatmap items' panels stay per teacher
    run; the energy verdict pools).
    ``on_progress``: told what is being read or drawn next (a 10-seed Locked Room report takes minutes).
    ``db``: the database URL the items' commands name (``--db``). Each section's ``runs`` name every
    run with its id and recipe hash."""
    say = on_progress or (lambda message: None)
    out = Path(out)
    figs = out / "figures"

    def cmd(args):
        return _cmd([*args, *[a for s in study_args for a in ("--study", s)],
                     *(["--pool-teacher-seeds"] if pool_teacher_seeds else []), *(["--db", db] if db else [])])
    transfers = runs[runs["kind"] == "transfer"].reset_index(drop=True)
    teacher_ids = set(transfers["teacher_run_id"].dropna().astype(int)) | set(runs.loc[runs["kind"] == "teacher", "id"])
    teachers = pd.DataFrame([store.get_run(int(i)) for i in sorted(teacher_ids)])
    if not transfers.empty:
        say(f"evaluations and guidance counts of {len(transfers)} transfer runs")
    table = run_table(store, transfers, pool_teacher_seeds) if not transfers.empty else pd.DataFrame()
    pooled = (_pooled_teachers(store, {int(t) for t in transfers["teacher_run_id"].dropna()})
              if pool_teacher_seeds and not transfers.empty else None)
    sections: list[Section] = [item_envs(pictures, figs)] if pictures is not None else []
    if networks is not None:
        sections.append(item_networks(networks, figs, _cmd(["report", "paper", *study_args, "--out", "OUT",
                                                              *(["--db", db] if db else [])])))
    energy: dict[str, Section] = {}   # per env: the energy item (its histograms feed the setups figure)
    across: list[str] = []            # envs of families with the setups item (Overcooked's Figs. 6-7)
    for env in sorted(transfers["env"].unique()) if not transfers.empty else []:
        family = _family(table, env)
        items = _items(family_record(family))
        if "setups" in items:
            across.append(env)
        n = int((transfers["env"] == env).sum())
        if "transfer-grid" in items:
            say(f"{env}: relative transfer performance and guidance")
            sections += [item_transfer_grid(store, table, env, figs, cmd), item_guidance(store, table, env, figs, cmd)]
        say(f"{env}: evaluation curves of {n} runs")
        sections.append(item_curves(store, table, transfers, env, figs, cmd, family))
        say(f"{env}: energy scores of every recorded step of {n} runs (the slow part)")
        energy[env] = item_energy(store, transfers, env, figs, cmd, family, pooled)
        sections.append(energy[env])
        if (table.loc[table["env"] == env, "method"] == auto_gate.AUTO).any():
            say(f"{env}: the threshold-free gate against the best fixed q")
            record = family_record(family)
            sections.append(auto_gate.item_auto(store, table, env, energy[env], figs, cmd, _teacher_names(store, table),
                                                record.headline_eval,
                                                record.eval_labels.get(record.headline_eval, "evaluation return"),
                                                record.eval_bounds.get(record.headline_eval)))
        if "regularisation" in items:
            say(f"{env}: energy regularisation and the energy heatmap")
            sections += [item_regularisation(store, table, env, figs, cmd), item_heatmap(store, transfers, env, figs, cmd)]
    if across:
        say(f"the setups figure: {len(across)} setup(s)")
        first = next(i for i, sec in enumerate(sections) if sec.key in ("curves", "energy") and across[0] in sec.title)
        sections.insert(first, setups.item_setups(store, table, transfers, across, energy,
                                                  lambda env: family_record(_family(table, env)), figs, cmd,
                                                  _teacher_names(store, table)))
    if not teachers.empty:
        say(f"teachers ({len(teachers)}), tables and sensitivity")
        sections.append(item_teachers(store, teachers, cmd, figs))
        sections.append(item_tables(store, transfers, teachers, cmd))
        sections.append(item_sensitivity(store, teachers, cmd))
    known = {r["name"]: r for r in [*runs.to_dict("records"), *teachers.to_dict("records")]}
    for sec in sections:
        sec.runs = [run_ref(known[n]) if n in known else n for n in sec.runs]
    return sections


def seed_note(store, runs: pd.DataFrame, pool_teacher_seeds: bool) -> str:
    """What the students' intervals cover: student seeds only where every row's students share one
    teacher run (one teacher seed), student and teacher seeds where rows pool teacher seeds."""
    ids = {int(t) for t in runs.loc[runs["kind"] == "transfer", "teacher_run_id"].dropna()} if "kind" in runs else set()
    if not ids:
        return ""
    pooled = {}
    if pool_teacher_seeds:
        for tid, (row, _) in _pooled_teachers(store, ids).items():
            pooled.setdefault(row, []).append(tid)
    if not any(len(m) > 1 for m in pooled.values()):
        return ("The students' intervals cover student seeds only: every row's students share one teacher run "
                "(one teacher seed), so a teacher's own seed-to-seed variation is not in them.")
    return ("Rows whose teacher label names several teacher seeds (`--pool-teacher-seeds`) cover student and "
            "teacher seeds together; every other row's students share one teacher run, and its interval covers "
            "student seeds only.")
