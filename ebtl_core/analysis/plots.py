"""Figures rebuilt from the store (matplotlib, Agg backend: no display needed)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ebtl_core.methods.registry import method_order


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def figure_formats() -> set[str]:
    """The file suffixes (without the dot) a figure can be saved as: matplotlib's Agg canvas's."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    return set(FigureCanvasAgg.get_supported_filetypes())


def _save(plt, fig, out: Path) -> Path:
    """Save ``fig`` as ``out`` (the format its suffix names) through a temporary file in the same
    directory renamed over it: the file is whole or not there, and a failure leaves nothing behind."""
    import os
    import tempfile
    fig.tight_layout()
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
        os.close(fd)
        try:
            fig.savefig(tmp, dpi=120, format=out.suffix.lstrip(".").lower() or "png")
            mask = os.umask(0)
            os.umask(mask)
            os.chmod(tmp, 0o666 & ~mask)   # as a plain open() would make it (mkstemp makes it 0600)
            os.replace(tmp, out)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    finally:
        plt.close(fig)
    return out


def method_label(row) -> str:
    """A curve's name: the method (``teacher`` for a teacher run), with EBTL's q."""
    if not isinstance(row.get("method"), str):
        return "teacher"
    q = row.get("q")
    return f"{row['method']} (q={q:g})" if q is not None and not (isinstance(q, float) and np.isnan(q)) else row["method"]


#: the panels of ``report plot``, top to bottom: (metric, y label); a panel is drawn where any run recorded it
CURVE_METRICS = (("return", "evaluation return"), ("success", "evaluation success rate"),
                 ("guided", "guided fraction (teacher acts)"))


def curves_frame(store, runs: pd.DataFrame) -> pd.DataFrame:
    """Long frame of training curves: label, method, group, seed, env, run, metric, step, value. The
    metrics: ``return`` and ``success`` (per evaluation; success where the env records it) and
    ``guided`` (the share of a rollout's steps where the teacher acted, per update: the
    ``guided_fraction`` metric of students with a teacher). A label is one configuration group: its
    method (``teacher`` for teacher runs) and the keys that vary among the runs of its kind."""
    from ebtl_core.analysis.tables import VALUE_COLUMNS, run_summaries
    parts = []
    for _, of_kind in runs.groupby("kind", sort=False):   # teachers and students: labels within each kind
        summaries = run_summaries(store, of_kind.reset_index(drop=True), guidance=False)
        fixed = {"id", "name", "env", "method", "q", "seed", "teacher", "steps", "group", *VALUE_COLUMNS}
        varying = [c for c in summaries.columns if c not in fixed]
        several_teachers = summaries["teacher"].dropna().nunique() > 1
        for row in summaries.to_dict("records"):
            label = method_label(row)
            extra = [f"{c}={row[c]:g}" if isinstance(row[c], float) else f"{c}={row[c]}" for c in varying
                     if c != "teacher_run" and row[c] is not None and row[c] == row[c]]
            if extra:
                label += " " + " ".join(extra)
            if several_teachers and row["teacher"] is not None and row["teacher"] == row["teacher"]:
                label += f" [teacher {store.get_run(int(row['teacher']))['name']}]"
            e = store.evaluations(row["id"])
            frames = [e[["step"]].assign(metric="return", value=e["mean_return"])]
            if e["success_rate"].notna().any():
                frames.append(e[["step"]].assign(metric="success", value=e["success_rate"]))
            if row["teacher"] is not None and row["teacher"] == row["teacher"]:
                g = store.metrics(row["id"], "guided_fraction")
                if not g.empty:
                    frames.append(g[["step"]].assign(metric="guided", value=g["value"]))
            for f in frames:
                parts.append(f.assign(label=label, method=row["method"] if isinstance(row["method"], str) else "teacher",
                                      seed=row["seed"], env=row["env"], group=row["group"], run=row["id"]))
    columns = ["label", "method", "group", "seed", "env", "run", "metric", "step", "value"]
    return pd.concat(parts, ignore_index=True)[columns] if parts else pd.DataFrame(columns=columns)


def _smooth(values: np.ndarray, window: int = 5) -> np.ndarray:
    """A centred moving average (per-update metrics are noisy; evaluations are left as they are)."""
    if len(values) < window:
        return values
    return pd.Series(values).rolling(window, center=True, min_periods=1).mean().to_numpy()


def plot_curves(curves: pd.DataFrame, out: Path, title: str | None = None) -> Path:
    """Mean over seeds per configuration with a ±1 std band (labelled in the legend), one column per
    env and one row per metric that any run recorded: evaluation return, success rate, guided fraction."""
    plt = _pyplot()
    from matplotlib.patches import Patch
    envs = sorted(curves["env"].unique())
    metrics = [(m, y) for m, y in CURVE_METRICS if (curves["metric"] == m).any()]
    fig, axes = plt.subplots(len(metrics), len(envs), figsize=(6 * len(envs), 3.2 * len(metrics) + 0.8),
                             squeeze=False, sharex="col")
    colors = {}
    for col, env in enumerate(envs):
        of_env = curves[curves["env"] == env]
        labels = sorted(of_env["label"].unique(),
                        key=lambda l: (method_order(of_env.loc[of_env["label"] == l, "method"].iloc[0]), l))
        for row, (metric, ylabel) in enumerate(metrics):
            ax = axes[row][col]
            sub = of_env[of_env["metric"] == metric]
            banded = False
            for label in labels:
                c = sub[sub["label"] == label]
                if c.empty:
                    continue
                # align seeds on a common step grid (evaluations land on the first batch past each boundary)
                grid = np.linspace(c["step"].min(), c["step"].max(), 50)
                # one curve per run (runs of a seed repeated in a group stay apart, not merged)
                ys = []
                for _, g in c.groupby(["group", "seed", "run"]):
                    g = g.sort_values("step")
                    v = g["value"].to_numpy(dtype=float)
                    ys.append(np.interp(grid, g["step"], _smooth(v) if metric == "guided" else v))
                ys = np.array(ys)
                mean, std = ys.mean(0), ys.std(0)
                n = len(ys)
                line, = ax.plot(grid, mean, color=colors.get(label), label=f"{label} ({n} seed{'s' * (n != 1)})")
                colors.setdefault(label, line.get_color())
                if n > 1:
                    ax.fill_between(grid, mean - std, mean + std, alpha=0.15, color=colors[label])
                    banded = True
            ax.set_ylabel(ylabel)
            if metric in ("success", "guided"):
                ax.set_ylim(-0.02, 1.02)
            if row == 0:
                ax.set_title(env)
                handles, names = ax.get_legend_handles_labels()
                handles.append(Patch(color="grey", alpha=0.3))
                names.append("shaded: mean ± 1 std over seeds" + ("" if banded else " (one seed each: none)"))
                ax.legend(handles, names, fontsize=8)
            if row == len(metrics) - 1:
                ax.set_xlabel("env steps")
            if sub.empty:
                ax.text(0.5, 0.5, "not recorded for these runs", ha="center", va="center", transform=ax.transAxes, color="grey")
    if title:
        fig.suptitle(title)
    return _save(plt, fig, out)


def plot_energy(teacher_scores: np.ndarray, steps: pd.DataFrame, tau: float | None, out: Path, title: str | None = None) -> Path:
    """Energy-score histograms: the teacher's training states vs target states labelled familiar / unfamiliar."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    familiar = steps["familiar"].fillna(False).astype(bool).to_numpy()
    phi = steps["phi"].to_numpy(dtype=float)
    lo, hi = np.nanmin([teacher_scores.min(), phi.min()]), np.nanmax([teacher_scores.max(), phi.max()])
    bins = np.linspace(lo, hi, 60)
    ax.hist(teacher_scores, bins=bins, density=True, alpha=0.5, label="teacher training states (source)")
    ax.hist(phi[familiar], bins=bins, density=True, alpha=0.5, label="target, familiar")
    ax.hist(phi[~familiar], bins=bins, density=True, alpha=0.5, label="target, unfamiliar")
    if tau is not None and np.isfinite(tau):
        ax.axvline(tau, color="k", linestyle="--", label=f"tau = {tau:.2f}")
    ax.set_xlabel("energy score phi(s) = T logsumexp(f(s)/T)")
    ax.set_ylabel("density")
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    return _save(plt, fig, out)
