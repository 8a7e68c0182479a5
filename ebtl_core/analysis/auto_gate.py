"""The threshold-free gate (``ebtl_auto``, issue 29) against what a user could not have chosen: per
target env and teacher, EBTL-auto beside the best fixed-q EBTL configuration chosen after the fact
(the highest mean AUC) and no transfer, by seed-paired AUC differences; and whether the label-free
separation D it gates on agrees with the ground-truth AUROC of the same runs' states (Spearman's rho
over every EBTL-family run with both).

It reads the run table and the energy item's per-run AUROC and D (``Section.data``)."""
from __future__ import annotations

import numpy as np
import pandas as pd

from ebtl_core.analysis import evalcurves, stats
from ebtl_core.analysis.claims import Verdict, combine, fmt, p_text
from ebtl_core.analysis.config import flat_config
from ebtl_core.analysis.evalcurves import baseline, configurations, of_teacher
from ebtl_core.analysis.figures import _panel_title, _panels, _save, color
from ebtl_core.analysis.page import INTERVALS, Section, _fmt_ci, _table, paired_difference
from ebtl_core.analysis.verdicts import CLEAR_AUROC

AUTO = "ebtl_auto"


def _teacher_rows(t: pd.DataFrame, teacher):
    """One teacher's panel: (its configurations, the best fixed-q EBTL one (label, rows) chosen after the
    fact by mean AUC, how many fixed-q cells it was chosen from)."""
    tt = of_teacher(t, teacher)
    configs = list(configurations(t, tt))
    ebtl = [(label, g) for label, method, _, g in configs if method == "ebtl"]
    best = max(ebtl, key=lambda lg: lg[1]["auc"].mean()) if ebtl else (None, None)
    return tt, configs, best, len(ebtl)


def _bars(store, ids) -> list[float]:
    """The gate's bars (``min_separation``) the EBTL-auto runs ``ids`` were trained with, as their
    stored recipes resolved them (a study may set 3 where the default is 2)."""
    return sorted({float(flat_config(store.get_run(int(i))["recipe_text"])["transfer.ebtl_auto.min_separation"])
                   for i in ids})


def _mean_text(g: pd.DataFrame, column: str, method: str) -> str:
    """A guidance rate's mean over seeds; "–" for no transfer or where no run was guided at all."""
    value = g[column].mean() if method != "none" else float("nan")
    return "–" if value != value else f"{value:.3f}"


def _verdict(name: str, label: str, auto, best, best_label, none, n_fixed) -> tuple[str, str]:
    """A1 for one EBTL-auto configuration, by seed-paired AUC differences: (verdict word, measured)."""
    to_best, _, n_best = paired_difference(best, auto)
    best_none, _, n_bn = paired_difference(none, best)
    auto_none, _, n_an = paired_difference(none, auto)
    if min(n_best, n_bn, n_an) < 2 or to_best[1] != to_best[1]:
        return "inconclusive", f"{name}, {label}: fewer than two seeds paired with the best cell and no transfer"
    within = to_best[2] >= 0                              # not detectably below the best cell
    guard = best_none[2] < 0 or auto_none[2] >= 0         # below no transfer only where the best cell is too
    word = "agrees" if within and guard else "disagrees"
    return word, (f"{name}, {label}: AUC minus the best of {n_fixed} fixed-q cell(s) ({best_label}), same seed, "
                  f"{fmt(*to_best)} ({n_best} pairs); minus no transfer's {fmt(*auto_none)}, the best cell's "
                  f"{fmt(*best_none)}")


def item_auto(store, table: pd.DataFrame, env: str, energy: Section | None, out_dir, cmd, names: dict,
              key: str = "mean_return", key_label: str = "evaluation return",
              bounds: tuple[float, float] | None = None) -> Section:
    """``key``: the evaluation key the AUCs are of (the family's headline: Overcooked's correct deliveries);
    ``bounds``: the range its values lie in (the family's ``eval_bounds``), which the AUC intervals are cut to."""
    sec = Section("auto", f"The threshold-free gate (EBTL-auto) against the best fixed q — {env}",
                  "beyond the paper (its limitation: a threshold to choose)", command=cmd(["report", "auto"]))
    t = table[table["env"] == env]
    if key != "mean_return":
        t = t.assign(auc=[evalcurves.results(store, i, key)["auc"] for i in t["id"]])
    teachers = sorted(t.loc[t["method"] == AUTO, "teacher"].dropna().unique())
    rows, words, parts, panels = [], [], [], []
    for teacher in teachers:
        tt, configs, (best_label, best), n_fixed = _teacher_rows(t, teacher)
        name = names.get(teacher, str(teacher))
        for label, method, _, g in configs:
            if method not in (AUTO, "none", "ebtl") or (method == "ebtl" and label != best_label):
                continue
            none = baseline(tt, g)   # the same setting and budget
            row = {"teacher": name, "configuration": label + (" (best fixed q, chosen after the fact)" if method == "ebtl" else ""),
                   f"AUC of {key_label} [95% CI]": _fmt_ci(*stats.interval(g["auc"], "mean", method=INTERVALS, bounds=bounds)),
                   "guided fraction": _mean_text(g, "guided_fraction", method),
                   "correct rate": _mean_text(g, "correct_rate", method)}
            for other, what in ((none, "no transfer's"), (best, "best fixed q's")):
                if method == AUTO and other is not None and len(other):
                    ci, p, n = paired_difference(other, g)
                    row[f"AUC − {what}, same seed [95% CI]"] = f"{_fmt_ci(*ci)} ({p_text(p)}, {n} pairs)"
                else:
                    row[f"AUC − {what}, same seed [95% CI]"] = "–"
            row["seeds"] = len(g)
            rows.append(row)
            panels.append((name, label, method, g))
            if method == AUTO and best is not None and len(none):
                word, text = _verdict(name, label, g, best, best_label, baseline(tt, best), n_fixed)
                words.append(word)
                parts.append(text)
    if not rows:
        sec.missing = "needs EBTL-auto runs with a teacher (and fixed-q EBTL and no-transfer runs beside them)"
        return sec
    per_run = pd.DataFrame([{**r, "teacher": d["name"]} for d in (energy.data.values() if energy is not None else [])
                            for r in d["per_run"]],
                           columns=["id", "method", "auroc", "separation", "separation_recomputed", "teacher"]).dropna()
    rho = stats_rho(per_run)
    bars = _bars(store, t.loc[t["method"] == AUTO, "id"])
    bar_text = " and ".join(f"D = {b:g}" for b in bars)
    within = {name: stats_rho(g) for name, g in per_run.groupby("teacher")} if len(per_run) else {}
    fig, axes = _panels(len(teachers) + (1 if len(per_run) >= 3 else 0), 5.0, 3.6)
    for ax, teacher in zip(axes, teachers):
        name = names.get(teacher, str(teacher))
        mine = [(label, method, g) for n, label, method, g in panels if n == name]
        for x, (label, method, g) in enumerate(mine):
            point, low, high = stats.interval(g["auc"], "mean", method=INTERVALS, bounds=bounds)
            ax.errorbar([x], [point], yerr=[[point - low if low == low else 0], [high - point if high == high else 0]],
                        fmt="o", capsize=4, color=color(method))
            ax.scatter(np.full(len(g), x) + 0.12, g["auc"], s=8, alpha=0.5, color=color(method))
        ax.set_xticks(range(len(mine)), [label for label, _, _ in mine], fontsize=7, rotation=15)
        ax.set_ylabel(f"AUC of {key_label} (mean, 95% t; dots: seeds)", fontsize=8)
        ax.set_title(_panel_title(name), fontsize=8)
    if len(per_run) >= 3:
        ax = axes[len(teachers)]
        for method, g in per_run.groupby("method"):
            ax.scatter(g["separation"], g["auroc"], s=12, alpha=0.7, color=color(method), label=method)
        for bar in bars:
            ax.axvline(bar, color="#2ca02c", ls=":", lw=1)
        ax.axhline(0.5, color="#d62728", ls=":", lw=1)
        ax.axhline(CLEAR_AUROC, color="#d62728", ls="--", lw=0.8)   # C2's bar
        ax.set_xlabel(f"separation D per run (label-free; dotted: {bar_text}, the gate's bar"
                      f"{'s' if len(bars) > 1 else ''} here)")
        ax.set_ylabel(f"AUROC of phi (familiar labels; dotted 0.5, dashed {CLEAR_AUROC:g})", fontsize=8)
        ax.set_title(f"every EBTL-family run: Spearman rho {rho[0]:.2f} ({p_text(rho[1])}, {len(per_run)} runs)", fontsize=8)
        ax.legend(fontsize=6)
    sec.figures.append(_save(fig, out_dir, f"auto_{env}"))
    # every EBTL-family run's D, AUROC and AUC beside the figure: what pooling over tasks (each task's
    # report on its own database) reads without the databases; ids are this database's, names are not
    csv = out_dir / f"auto_{env}_runs.csv"
    per_run.assign(env=env, key=key).merge(t[["id", "name", "auc"]], on="id", how="left").sort_values("id").to_csv(
        csv, index=False, float_format="%.6g")
    if words:
        sec.verdicts = [Verdict("A1", "; ".join(parts) + ".", combine(words),
                                "per teacher and EBTL-auto configuration, by seed-paired AUC differences with 95% t "
                                "intervals: agrees where the difference to the best fixed-q cell (chosen after the fact, "
                                "by mean AUC over the same seeds: a choice that favours the cell) is not below 0 (its "
                                "interval reaches 0 or above) and, where the best cell's difference to no transfer is "
                                "not below 0, EBTL-auto's is not either; disagrees otherwise; inconclusive with fewer "
                                "than two pairs")]
    sec.rows = rows
    sec.body = (_table(rows, list(rows[0])) +
                f"\nThe gate opens where the window's D reaches {bar_text} (`transfer.ebtl_auto.min_separation` "
                f"of these runs). Guided fraction: teacher actions / steps; correct rate: those in familiar states / teacher actions. "
                f"The label-free D against the ground truth: Spearman rho {fmt(rho[0], float('nan'), float('nan'), 2)} "
                f"({p_text(rho[1])}) between each EBTL-family run's mean D over its updates and the AUROC of its own "
                f"states' phi, over {len(per_run)} runs of this env (pooled over teachers it mostly measures the gap "
                f"between them, and its p-value treats the runs as independent); within each teacher: "
                + "; ".join(f"{n}: rho {fmt(r, float('nan'), float('nan'), 2)} ({p_text(pv)}, "
                            f"{int((per_run['teacher'] == n).sum())} runs)" for n, (r, pv) in within.items()) + ". "
                f"Per run: [{csv.parent.name}/{csv.name}]({csv.parent.name}/{csv.name}).\n")
    sec.runs = sorted(t.loc[t["method"].isin([AUTO, "none", "ebtl"]), "name"])
    return sec


def stats_rho(per_run: pd.DataFrame) -> tuple[float, float]:
    """Spearman's rho of D and AUROC over runs, and its p-value (NaN with fewer than 3 runs)."""
    if len(per_run) < 3 or per_run["separation"].nunique() < 2 or per_run["auroc"].nunique() < 2:
        return float("nan"), float("nan")
    from scipy.stats import spearmanr
    r = spearmanr(per_run["separation"], per_run["auroc"])
    return float(r.statistic), float(r.pvalue)
