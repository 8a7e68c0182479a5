"""The paper's Figs. 6-7 across setups: for every transfer setup of a family that declares the
``setups`` report item (Overcooked), one column: above, the teacher's energy scores of its source
states beside the target states its students visited (familiar / unfamiliar), with the KL divergence;
below, the family's headline evaluation key (Overcooked: correct deliveries per episode) per method,
mean and 95% t band over seeds. At most 3 setups a row. With it, a table per setup and configuration
(that key's AUC and final value, the seed-paired difference to no transfer) and the verdicts on C6,
C7 and C8.

It draws the energy item's histograms (``Section.data``) rather than reading every step again."""
from __future__ import annotations

import numpy as np
import pandas as pd

from ebtl_core.analysis import evalcurves, stats, verdicts
from ebtl_core.analysis.config import flat_config
from ebtl_core.analysis.figures import ENERGY_PARTS, _legend_below, _plt, _save, _steps_axis, color
from ebtl_core.analysis.page import INTERVALS, Section, _fmt_ci, _table, paired_to_none


#: rooms in the paper's figure order (Simple Room: Fig. 6, Ring Room: Fig. 7); another family's follow, by name
ROOM_ORDER = {room: i for i, room in enumerate(verdicts.PAPER_ROOMS)}


def setup_name(record, env: str) -> tuple[str, str, tuple]:
    """(room, setup, shift key) of a target env: the family's ``setup`` where it has one, else the env
    label alone (no shift order: C7's trend is then not tested)."""
    if record.setup is not None:
        return record.setup(env)
    return "", env, ()


def _horizon(runs: pd.DataFrame) -> float:
    """The schedule's length (``train.steps``) of ``runs``: a run stopped early (``train.stop_at``) still
    decays its guidance and shaping over it, so a reduced study names the fraction it ran."""
    if "recipe_text" not in runs or runs.empty:
        return float("nan")
    return float(max(flat_config(t).get("train.steps") or 0 for t in runs["recipe_text"])) or float("nan")


def _columns(energy: dict[str, Section], table: pd.DataFrame, runs: pd.DataFrame, envs: list[str], record_of) -> list[dict]:
    """One column per (setup, teacher) with energy histograms, in (room, shift) order."""
    cols = []
    for env in envs:
        room, name, shift = setup_name(record_of(env), env)
        sec = energy.get(env)
        rows = table[table["env"] == env]
        teachers = sorted(rows["teacher"].dropna().unique())
        n = float(rows["steps"].max())
        steps = f", {n / 1e6:.3g}M steps" if n >= 1e6 else f", {n / 1e3:.3g}K steps"   # a reduced horizon shows in every label
        for tid in teachers:
            data = sec.data.get(int(tid)) if sec is not None else None
            # --pool-teacher-seeds: the energy item stays per teacher run, so the column's scores are its first's
            pooled = runs.loc[runs["id"].isin(rows.loc[rows["teacher"] == tid, "id"]), "teacher_run_id"].nunique()
            cols.append({"env": env, "room": room, "setup": name, "shift": shift, "teacher": tid,
                         "energy": data, "pooled": pooled, "label": f"{room + ', ' if room else ''}{name}{steps}",
                         "ran": n, "horizon": _horizon(runs[runs["id"].isin(rows["id"])])})
    # the paper's order: Simple Room (Fig. 6) before Ring Room (Fig. 7), then by covariate shift
    return sorted(cols, key=lambda c: (ROOM_ORDER.get(c["room"], len(ROOM_ORDER)), c["room"], c["shift"], c["setup"],
                                       str(c["teacher"])))


#: the guidance columns the setups table shows, with their labels (of ``frame.GUIDANCE``, from the step records)
GUIDANCE_SHOWN = (("guided_fraction", "guided fraction"), ("correct_rate", "correct-guidance rate"))


def _share(g: pd.DataFrame, column: str) -> str:
    """A guidance share's mean over ``g``'s runs with its 95% interval, cut to [0, 1]; "–" where it is
    undefined: no transfer (no teacher) or, for the correct-guidance rate, a teacher that never acted
    (fine-tuning, kickstarting: guided fraction 0)."""
    values = g[column].dropna() if column in g else pd.Series(dtype=float)
    return _fmt_ci(*stats.interval(values, "mean", method=INTERVALS, bounds=stats.SHARE)) if len(values) else "–"


def _run_values(store, g: pd.DataFrame, key: str) -> pd.DataFrame:
    rows = [{"seed": r["seed"], **evalcurves.results(store, int(r["id"]), key)} for r in g.to_dict("records")]
    return pd.DataFrame(rows, columns=["seed", "auc", "final"]).dropna()   # a run that never recorded the key: no seed of it


def _late(store, g: pd.DataFrame, key: str) -> tuple[list[float], list[float]]:
    """Per run over the second half of its evaluations: the least-squares slope of ``key`` per million
    steps (C8's "falls as training goes on") and the mean (its spread across seeds: "unstable")."""
    slopes, means = [], []
    for r in g.to_dict("records"):
        e = evalcurves.series(store.evaluations(int(r["id"])), key).sort_values("step")
        late = e[e["step"] >= e["step"].max() / 2]
        if len(late) >= 3:
            slopes.append(float(np.polyfit(late["step"].to_numpy(float) / 1e6, late["mean_return"].to_numpy(float), 1)[0]))
            means.append(float(late["mean_return"].mean()))
    return slopes, means


def item_setups(store, table: pd.DataFrame, runs: pd.DataFrame, envs: list[str], energy: dict[str, Section],
                record_of, out_dir, cmd, names: dict) -> Section:
    """Figs. 6-7 over ``envs`` (the target envs of families with the item); ``energy``: the energy
    item's section per env; ``record_of(env)``: its family record; ``names``: teacher id -> label."""
    first = record_of(envs[0])
    key = first.headline_eval
    ylabel = first.eval_labels.get(key, key)
    cut = first.eval_bounds.get(key)   # its bands and intervals are cut to the range it lies in
    sec = Section("setups", "Energy scores and returns across the transfer setups",
                  first.paper_figures.get("setups", "Figs. 6-7"), command=cmd(["report", "setups"]))
    cols = _columns(energy, table, runs, envs, record_of)
    if not cols:
        sec.missing = "needs transfer runs with a teacher in at least one setup"
        return sec
    plt = _plt()
    ncols = min(3, len(cols))
    nrows = -(-len(cols) // ncols)
    fig, axes = plt.subplots(2 * nrows, ncols, figsize=(5.2 * ncols, 3.3 * 2 * nrows), squeeze=False)
    for ax in axes.flat[:]:
        ax.set_visible(False)
    fig._ebtl_layout = {"panels": 2 * len(cols), "rows": 2 * nrows, "cols": ncols}
    rows, c6, c8, c7, where = [], {}, {}, [], {}
    # one line style per configuration label over every column (a label looks the same everywhere)
    styles = {label: style for label, _, style, _ in evalcurves.configurations(table, table[table["env"].isin(envs)])}
    for i, col in enumerate(cols):
        top, bottom = axes[2 * (i // ncols)][i % ncols], axes[2 * (i // ncols) + 1][i % ncols]
        top.set_visible(True)
        bottom.set_visible(True)
        teacher = names.get(col["teacher"], str(col["teacher"]))
        e = col["energy"]
        if e is not None:
            for part, (label, c) in zip(("source", "familiar", "unfamiliar"), ENERGY_PARTS):
                if part in e["hists"]:
                    dens, n = e["hists"][part]
                    top.stairs(dens, e["edges"], fill=True, alpha=0.25, color=c)
                    top.stairs(dens, e["edges"], lw=1.3, color=c, label=label)
            kl = e["kl"]
            top.set_title(f"{col['label']}\nKL(source || target) {kl['target']:.3f}; familiar {kl['familiar']:.3f}, "
                          f"unfamiliar {kl['unfamiliar']:.3f}" + (f"\n(scores: the first of {col['pooled']} pooled teacher "
                                                                  "seeds' students)" if col["pooled"] > 1 else ""), fontsize=8)
            only = f" (its own students only, 1 of {col['pooled']} pooled teacher seeds)" if col["pooled"] > 1 else ""
            c7.append({"name": f"{col['label']}, teacher {e['name']}{only}", "room": col["room"], "setup": col["setup"],
                       "shift": col["shift"], "regularised": e["regularised"], "kl": kl,
                       "aurocs": [r["auroc"] for r in e["per_run"]], "familiar_shift": e["familiar_shift"]})
        else:
            top.set_title(f"{col['label']}\n(no step records with phi)", fontsize=8)
        top.set_xlabel("energy score phi(s)", fontsize=8)
        top.set_ylabel("density", fontsize=8)
        tt = evalcurves.of_teacher(table[table["env"] == col["env"]], col["teacher"])
        per_config = {}
        for label, method, style, g in evalcurves.configurations(table, tt):
            sub = runs[runs["id"].isin(g["id"])]
            grid, ys = evalcurves.curves(store, sub, key=key)
            if len(ys):   # runs that recorded the key (an older database may have none)
                mean, low, high = stats.curve_band(ys, method=INTERVALS, bounds=cut)
                bottom.plot(grid, mean, **styles.get(label, style), markevery=max(1, len(grid) // 10), markersize=4,
                            color=color(method), label=label)
                bottom.fill_between(grid, low, high, alpha=0.10, color=color(method))
            vals = _run_values(store, g, key)
            per_config[label] = (method, vals, g)
            row = {"setup": col["label"], "teacher": teacher, "configuration": label,
                   f"AUC of {key} [95% CI]": _fmt_ci(*stats.interval(vals["auc"], "mean", method=INTERVALS, bounds=cut)),
                   f"final {key} [95% CI]": _fmt_ci(*stats.interval(vals["final"], "mean", method=INTERVALS, bounds=cut))}
            # the same seed's no-transfer run, same setting and budget
            row.update(paired_to_none(_run_values(store, evalcurves.baseline(tt, g), key) if method != "none" else None, vals))
            row.update({f"{name} [95% CI]": _share(g, column) for column, name in GUIDANCE_SHOWN})
            row["seeds"] = len(vals)
            rows.append(row)
        name = f"{col['label']}, teacher {teacher}"
        c6[name] = per_config
        where[name] = {k: col[k] for k in ("room", "setup", "ran", "horizon")}
        if col["room"].lower().startswith("ring"):
            # EBTL as C6 judges it: its configuration with the highest mean AUC (the paper's EBTL is one setting)
            ebtl = [label for label, (m, vals, _) in per_config.items() if m == "ebtl" and len(vals)]
            best = max(ebtl, key=lambda label: per_config[label][1]["auc"].mean()) if ebtl else None
            c8[name] = {label: (m, *_late(store, g, key)) for label, (m, _, g) in per_config.items()
                        if m == "aa" or label == best}
        bottom.set_ylabel(ylabel, fontsize=8)
        bottom.set_title(f"teacher {teacher}", fontsize=8)
        _steps_axis(bottom)
    axes[0][0].legend(fontsize=6)   # the energy parts, once; the methods under the figure
    _legend_below(fig, list(axes[1::2].flat), ncol=4)
    fig.suptitle(f"Energy scores (top) and {ylabel} (bottom; mean over seeds, 95% t band) per setup", fontsize=9)
    sec.figures.append(_save(fig, out_dir, "setups"))
    sec.verdicts = [v for v in (verdicts.outperforms_everywhere(c6, where), verdicts.bimodal_and_shift(c7),
                                verdicts.advising_falls(c8, where)) if v]
    sec.rows = rows
    sec.body = (_table(rows, list(rows[0])) +
                f"\nPer setup (target task) and teacher: the {ylabel} of each configuration's runs, its AUC (the mean "
                "over training, trapezoids between evaluations) and final value with 95% t intervals over seeds, and "
                "the AUC minus the same seed's no-transfer AUC with a paired permutation test, and the guidance each "
                "got from its step records: the share of its training steps the teacher acted in (guided fraction) "
                "and the share of those in familiar states (correct-guidance rate). The energy panels are "
                "the energy item's histograms (source: the teacher's kept training states; target: every recorded "
                "step of the students, by the env's familiar label) and its KL estimator.\n")
    sec.runs = sorted(table.loc[table["env"].isin(envs), "name"])
    return sec
