"""One run's figures for a browser (`ebtl ui`): the evaluation curve, guidance over training and a
teacher's energy scores, each as PNG bytes. Reads only frames the store gives; matplotlib through its
object API (``Figure``, no pyplot state), so figures can be drawn in several threads at once."""
from __future__ import annotations

import io

import numpy as np
import pandas as pd

#: step bins of the per-step guidance record: a run of millions of steps is drawn from this many points
GUIDANCE_BINS = 100


def guidance_over_training(steps: pd.DataFrame, bins: int = GUIDANCE_BINS) -> pd.DataFrame:
    """Per-step records (columns global_step, phi, guided, familiar) downsampled to at most ``bins``
    stretches of global steps: for each, its first step, the rows in it, the energy score's mean and
    10th / 90th percentiles, the guided fraction, the correct-guidance rate (guided in a familiar
    state, of the guided steps; NaN with none guided) and the familiar fraction. A NULL guided /
    familiar counts as False; stretches without rows are left out."""
    cols = ["step", "rows", "phi_mean", "phi_lo", "phi_hi", "guided_fraction", "correct_rate", "familiar_fraction"]
    if steps.empty:
        return pd.DataFrame({c: [] for c in cols})
    g = steps["global_step"].to_numpy(np.int64)
    phi = steps["phi"].to_numpy(float) if "phi" in steps else np.full(len(g), np.nan)
    guided = steps["guided"].fillna(False).to_numpy(bool) if "guided" in steps else np.zeros(len(g), bool)
    familiar = steps["familiar"].fillna(False).to_numpy(bool) if "familiar" in steps else np.zeros(len(g), bool)
    order = np.argsort(g, kind="stable")
    g, phi, guided, familiar = g[order], phi[order], guided[order], familiar[order]
    edges = np.unique(np.linspace(g[0], g[-1] + 1, bins + 1).astype(np.int64))
    cuts = np.searchsorted(g, edges[1:-1], side="left")
    rows = []
    for sl_g, sl_phi, sl_guided, sl_fam in zip(np.split(g, cuts), np.split(phi, cuts), np.split(guided, cuts),
                                               np.split(familiar, cuts)):
        n = len(sl_g)
        if n == 0:
            continue
        finite = sl_phi[np.isfinite(sl_phi)]
        lo, mean, hi = (np.quantile(finite, 0.1), finite.mean(), np.quantile(finite, 0.9)) if len(finite) else (np.nan,) * 3
        n_guided = int(sl_guided.sum())
        rows.append((int(sl_g[0]), n, mean, lo, hi, n_guided / n,
                     (sl_guided & sl_fam).sum() / n_guided if n_guided else np.nan, sl_fam.sum() / n))
    return pd.DataFrame(rows, columns=cols)


def _steps_label(v: float, _pos=None) -> str:
    """Tick labels of an env-steps axis: 500, 2.5K, 40K, 1.2M."""
    a = abs(v)
    return f"{v / 1e6:g}M" if a >= 1e6 else f"{v / 1e3:g}K" if a >= 1e3 else f"{v:g}"


def _figure(panels: int, height: float = 3.0, steps_axis: bool = True):
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter, MaxNLocator
    fig = Figure(figsize=(4.6 * panels, height), dpi=100, layout="constrained")
    axes = fig.subplots(1, panels, squeeze=False)[0]
    for ax in axes:
        ax.grid(alpha=0.3)
        if steps_axis:
            ax.set_xlabel("env steps")
            ax.xaxis.set_major_locator(MaxNLocator(nbins=6, steps=[1, 2, 2.5, 5, 10]))
            ax.xaxis.set_major_formatter(FuncFormatter(_steps_label))
    return fig, axes


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def evaluation_chart(evals: pd.DataFrame) -> bytes:
    """Return (mean ± 1 std over the evaluation's episodes) and, where recorded, success rate, against steps."""
    e = evals.sort_values("step")
    success = e["success_rate"].astype(float) if "success_rate" in e else pd.Series(dtype=float)
    has_success = bool(success.notna().any())
    fig, axes = _figure(2 if has_success else 1)
    x = e["step"].to_numpy(float)
    ret = e["mean_return"].to_numpy(float)
    std = e["std_return"].to_numpy(float) if "std_return" in e else np.zeros_like(ret)
    ax = axes[0]
    ax.fill_between(x, ret - np.nan_to_num(std), ret + np.nan_to_num(std), alpha=0.2, color="C0", label="± 1 std")
    ax.plot(x, ret, marker="o", ms=3, color="C0", label="mean return")
    ax.set_title("evaluation return (policy alone)", fontsize=10)
    ax.legend(fontsize=8, loc="best")
    if has_success:
        ax = axes[1]
        ax.plot(x, success.to_numpy(float), marker="o", ms=3, color="C2")
        ax.set_ylim(-0.05, 1.05)
        ax.set_title("evaluation success rate", fontsize=10)
    return _png(fig)


def guidance_chart(guided_metric: pd.DataFrame, binned: pd.DataFrame, tau: float | None = None,
                   tau_metric: pd.DataFrame | None = None) -> bytes:
    """Left: the guided fraction of each update (the ``guided_fraction`` metric) and, from the step
    records, how often guidance was correct (guided in a familiar state) and how often the student was
    in a familiar state. Right: the energy score phi of the visited states (mean, 10-90% band) beside
    the threshold tau."""
    fig, axes = _figure(2)
    ax = axes[0]
    if not guided_metric.empty:
        few = len(guided_metric) <= 60
        ax.plot(guided_metric["step"], guided_metric["value"], color="C1", lw=1.2, marker="o" if few else None, ms=3,
                label="guided fraction (per update)")
    if not binned.empty:
        if binned["correct_rate"].notna().any():
            ax.plot(binned["step"], binned["correct_rate"], color="C2", lw=1.2, label="correct guidance (of guided)")
        ax.plot(binned["step"], binned["familiar_fraction"], color="0.5", lw=1, ls=":", label="familiar states")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title("guidance over training", fontsize=10)
    ax.legend(fontsize=8, loc="best")
    ax = axes[1]
    if not binned.empty and binned["phi_mean"].notna().any():
        ax.fill_between(binned["step"], binned["phi_lo"], binned["phi_hi"], alpha=0.2, color="C0", label="phi 10-90%")
        ax.plot(binned["step"], binned["phi_mean"], color="C0", lw=1.2, label="phi mean")
    if tau_metric is not None and not tau_metric.empty and np.isfinite(tau_metric["value"]).any():
        ax.plot(tau_metric["step"], tau_metric["value"], color="k", ls="--", lw=1, label="tau")
    elif tau is not None and np.isfinite(tau):
        ax.axhline(tau, color="k", ls="--", lw=1, label=f"tau = {tau:.3g}")
    ax.set_title("energy score of visited states", fontsize=10)
    ax.legend(fontsize=8, loc="best")
    return _png(fig)


def energy_chart(scores: np.ndarray, ood: pd.DataFrame | None = None, tau: float | None = None) -> bytes:
    """Histograms of a teacher's energy scores: its training states, and the OOD set's familiar /
    unfamiliar states where stored."""
    fig, axes = _figure(1, height=3.0, steps_axis=False)
    ax = axes[0]
    parts = [("training states", np.asarray(scores, float))]
    if ood is not None and not ood.empty:
        fam = ood["familiar"].fillna(False).to_numpy(bool)
        phi = ood["phi"].to_numpy(float)
        parts += [("OOD set, familiar", phi[fam]), ("OOD set, unfamiliar", phi[~fam])]
    parts = [(label, v[np.isfinite(v)]) for label, v in parts if np.isfinite(v).any()]
    if parts:
        allv = np.concatenate([v for _, v in parts])
        lo, hi = float(allv.min()), float(allv.max())
        bins = np.linspace(lo, hi if hi > lo else lo + 1e-6, 50)
        for label, v in parts:
            ax.hist(v, bins=bins, density=True, alpha=0.5, label=f"{label} ({len(v):,})")
    if tau is not None and np.isfinite(tau):
        ax.axvline(tau, color="k", ls="--", lw=1, label=f"tau = {tau:.3g}")
    ax.set_xlabel("energy score phi(s)")
    ax.set_ylabel("density")
    ax.set_title("teacher energy scores", fontsize=10)
    ax.legend(fontsize=8, loc="best")
    return _png(fig)


def energy_summary(scores: np.ndarray) -> dict | None:
    """Count, mean and quantiles of a teacher's stored energy scores (None without scores), as `ebtl show run`."""
    scores = np.asarray(scores, float)
    if not len(scores):
        return None
    qs = (0.0, 0.1, 0.2, 0.5, 0.8, 0.9, 1.0)
    return {"count": int(len(scores)), "mean": float(scores.mean()),
            "quantiles": dict(zip((f"{q:g}" for q in qs), map(float, np.quantile(scores, qs))))}
