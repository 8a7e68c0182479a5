"""Interval estimates over seeds: IQM and mean with 95% intervals, Student's t (what the report pages
use: it holds its coverage at 3-10 seeds) or the percentile bootstrap (rliable's).

The statistics of Agarwal et al. 2021, "Deep Reinforcement Learning at the Edge of the Statistical
Precipice" (NeurIPS), as in their library ``rliable``; definitions and reasons in docs/statistics.md.

- IQM, the interquartile mean: the mean of the middle 50% of the values,
  ``scipy.stats.trim_mean(x, 0.25)`` (``rliable.metrics.aggregate_iqm``): ``floor(n/4)`` values cut
  at each end, so with fewer than 4 seeds it is the mean.
- Percentile bootstrap: ``reps`` resamples of the seeds with replacement; the interval is the
  ``(1 - confidence)/2`` and ``(1 + confidence)/2`` quantiles of the statistic over the resamples
  (``numpy.percentile``, linear interpolation), as ``rliable.library.get_interval_estimates(...,
  method="percentile")``.
- Stratified bootstrap (an aggregate over several tasks): the seeds are resampled within each task
  (never across tasks), as ``rliable.library.StratifiedBootstrap`` with ``task_bootstrap=False``.

Implemented with numpy (a seeded ``numpy.random.Generator``, PCG64), not ``rliable``: rliable 1.2.0
resolves against the project's pins but does not import here — its dependency ``arch`` (7.2.0, the
newest rliable accepts, ``arch<8``) fails at import with pandas 3 (``deprecate_kwarg()`` changed
signature), and it would add arch, statsmodels, seaborn, absl-py and five more packages for a few
lines of resampling. ``scipy.stats.bootstrap`` would do, but its resampling order is an internal
detail of scipy; here every interval is a documented function of ``(values, reps, seed)``.

Every function is pure and deterministic: the same values, ``reps`` and ``seed`` give the same
numbers, bit for bit. NaN values are ignored (a run without a value is not a seed of that value); with
one value the bounds are NaN (one seed says nothing about the spread), with none everything is NaN.
No torch, no store: numpy, scipy and pandas only.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

#: the statistics an interval can be computed for
STATISTICS = ("mean", "iqm")

#: interval methods: "percentile" (the percentile bootstrap, rliable's) and "t" (Student's t over the
#: seeds' standard error; the IQM's standard error from the bootstrap), which `ebtl report paper` uses
METHODS = ("percentile", "t")

#: the range of a share (a rate, an AUROC): what ``bounds=`` cuts its interval to
SHARE = (0.0, 1.0)

#: default bootstrap resamples (rliable's default for figures and profiles; enough for 95% bounds to
#: about +-0.01 of the spread of the statistic); ``reps`` raises it
DEFAULT_REPS = 2000

#: most resampled values held at once by curve_band (memory bound, ~64 MB of float64)
_CHUNK_VALUES = 8_000_000


def iqm(x, axis: int | None = None) -> float | np.ndarray:
    """Interquartile mean: the mean of the middle 50% of ``x`` (``scipy.stats.trim_mean(x, 0.25)``:
    ``floor(n/4)`` values cut at each end; rliable's ``aggregate_iqm``). ``axis=None`` pools every
    value. NaN for no values."""
    from scipy.stats import trim_mean

    a = np.asarray(x, dtype=float)
    if a.size == 0 or (axis is not None and a.shape[axis] == 0):
        return float("nan") if axis is None else np.full(np.delete(a.shape, axis), np.nan)
    out = trim_mean(a, 0.25, axis=axis)
    return float(out) if axis is None else np.asarray(out, dtype=float)


def _check(statistic: str, confidence: float, reps: int, method: str = "percentile") -> None:
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, not {method!r}")
    if statistic not in STATISTICS:
        raise ValueError(f"statistic must be one of {', '.join(STATISTICS)}, not {statistic!r}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be between 0 and 1 (exclusive), not {confidence!r}")
    if int(reps) != reps or reps < 1:
        raise ValueError(f"reps must be a positive integer, not {reps!r}")


def _values(x) -> np.ndarray:
    """``x`` as a 1-d float array without NaN."""
    a = np.asarray(x, dtype=float).ravel()
    return a[~np.isnan(a)]


def _stat(a: np.ndarray, statistic: str, axis: int | None = None):
    return iqm(a, axis=axis) if statistic == "iqm" else (float(a.mean()) if axis is None else a.mean(axis=axis))


def _boot(rng: np.random.Generator, a: np.ndarray, statistic: str, reps: int) -> np.ndarray:
    """``statistic`` of ``reps`` resamples of ``a`` (each ``a.size`` values drawn with replacement)."""
    return _stat(a[rng.integers(0, a.size, size=(int(reps), a.size))], statistic, axis=1)


def _bounds(boot: np.ndarray, confidence: float, axis: int = 0) -> tuple:
    q = [100.0 * (1.0 - confidence) / 2.0, 100.0 * (1.0 + confidence) / 2.0]
    low, high = np.percentile(boot, q, axis=axis)
    return low, high


def _t_quantile(confidence: float, df):
    from scipy.stats import t
    return t.ppf((1.0 + confidence) / 2.0, df)


def _se(a: np.ndarray, statistic: str, boot: np.ndarray | None, axis: int = 0):
    """The standard error of ``statistic`` over ``a`` (seeds along ``axis``): the mean's is s / sqrt(n)
    (ddof=1); the IQM's (with 4 or more seeds; with fewer it is the mean) is the standard deviation of
    its bootstrap resamples ``boot`` times sqrt(n / (n - 1)), the factor by which the bootstrap
    under-states the mean's variance."""
    n = a.shape[axis]
    if statistic == "mean" or n < 4:
        return np.std(a, axis=axis, ddof=1) / np.sqrt(n)
    return np.std(boot, axis=0, ddof=1) * np.sqrt(n / (n - 1.0))


def interval(x, statistic: str = "mean", confidence: float = 0.95, reps: int = DEFAULT_REPS,
             seed: int = 0, method: str = "percentile", bounds: tuple[float, float] | None = None) -> tuple[float, float, float]:
    """``(point, low, high)`` of ``statistic`` ("mean" or "iqm") over one group's per-seed values.
    ``method="percentile"``: a ``confidence`` percentile-bootstrap interval from ``reps`` resamples
    drawn by ``numpy.random.default_rng(seed)``: ``rng.integers(0, n, size=(reps, n))`` picks the
    seeds of each resample. ``method="t"``: ``point +- t_{n-1} x se`` (Student's t quantile with
    n - 1 degrees of freedom; ``se`` as :func:`_se`, the IQM's from the same resamples), which holds
    its coverage with 3 to 10 seeds where the percentile bootstrap does not (docs/statistics.md).
    NaN values are dropped first; one value gives ``(value, nan, nan)``, none gives ``(nan, nan, nan)``.
    ``bounds``: the range every value lies in (a share: (0, 1)); the interval is cut to it, which keeps
    its coverage (the mean lies in the range too) where a t interval of widely spread seeds runs past it."""
    if bounds is not None:
        point, low, high = interval(x, statistic, confidence, reps, seed, method)
        return point, (low if low != low else max(low, bounds[0])), (high if high != high else min(high, bounds[1]))
    _check(statistic, confidence, reps, method)
    a = _values(x)
    n = a.size
    if n == 0:
        return (float("nan"),) * 3
    point = _stat(a, statistic)
    if n == 1:
        return point, float("nan"), float("nan")
    if method == "t":
        boot = _boot(np.random.default_rng(seed), a, statistic, reps) if statistic == "iqm" and n >= 4 else None
        half = float(_t_quantile(confidence, n - 1)) * float(_se(a, statistic, boot))
        return float(point), float(point - half), float(point + half)
    low, high = _bounds(_boot(np.random.default_rng(seed), a, statistic, reps), confidence)
    return point, float(low), float(high)


def difference_interval(before, after, statistic: str = "mean", confidence: float = 0.95,
                        reps: int = DEFAULT_REPS, seed: int = 0, method: str = "percentile") -> tuple[float, float, float]:
    """``(point, low, high)`` of ``statistic(after) - statistic(before)`` for two independent groups of
    per-seed values (runs of two configurations), with a percentile-bootstrap interval: each
    resample draws each group's seeds with replacement from that group alone (``before`` first,
    then ``after``, from one ``default_rng(seed)``), as ``scipy.stats.bootstrap`` with two unpaired
    samples. An interval that excludes 0 says the two differ at that confidence. NaN values are
    dropped; a group with one value gives NaN bounds, an empty one all NaN. ``method="t"``: Welch's
    interval, ``point +- t_df x sqrt(se_a^2 + se_b^2)`` with the Welch-Satterthwaite degrees of
    freedom (each ``se`` as in :func:`interval`)."""
    _check(statistic, confidence, reps, method)
    a, b = _values(before), _values(after)
    if a.size == 0 or b.size == 0:
        return (float("nan"),) * 3
    point = _stat(b, statistic) - _stat(a, statistic)
    if a.size < 2 or b.size < 2:
        return point, float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    boot_a = _boot(rng, a, statistic, reps)   # before first: the order of the draws is documented
    if method == "t":
        va = float(_se(a, statistic, boot_a)) ** 2
        vb = float(_se(b, statistic, _boot(rng, b, statistic, reps))) ** 2
        if va + vb == 0.0:
            return float(point), float(point), float(point)
        df = (va + vb) ** 2 / (va ** 2 / (a.size - 1) + vb ** 2 / (b.size - 1))
        half = float(_t_quantile(confidence, df)) * float(np.sqrt(va + vb))
        return float(point), float(point - half), float(point + half)
    low, high = _bounds(_boot(rng, b, statistic, reps) - boot_a, confidence)
    return point, float(low), float(high)


def _aggregate(tasks: Sequence[np.ndarray], statistic: str, axis: int | None = None):
    """rliable's aggregates over tasks: mean = the mean of the per-task means (every task weighs the
    same); IQM = the IQM of all runs of all tasks pooled. ``axis=1``: per resample (arrays [reps, n_i])."""
    if statistic == "mean":
        return np.mean([t.mean(axis=axis) for t in tasks], axis=0)
    return iqm(np.concatenate(tasks, axis=-1) if axis is not None else np.concatenate(tasks), axis=axis)


def stratified_interval(groups: Mapping[str, object], statistic: str = "mean", confidence: float = 0.95,
                        reps: int = DEFAULT_REPS, seed: int = 0) -> tuple[float, float, float]:
    """``(point, low, high)`` of an aggregate over several tasks (``groups``: task -> per-seed values)
    with a stratified percentile bootstrap: each resample draws every task's seeds with replacement
    from that task's own seeds (in the order of ``groups``, all from one ``default_rng(seed)``), so
    tasks are never mixed. The aggregate is rliable's: "mean" = the mean over tasks of the per-task
    means, "iqm" = the IQM of every value of every task pooled. With one task this is exactly
    :func:`interval`. NaN values are dropped; a task with no values makes the aggregate NaN, and the
    bounds are NaN when any task has a single value (its spread is unknown)."""
    _check(statistic, confidence, reps)
    tasks = [_values(v) for v in groups.values()]
    if not tasks or any(t.size == 0 for t in tasks):
        return (float("nan"),) * 3
    point = float(_aggregate(tasks, statistic))
    if any(t.size < 2 for t in tasks):
        return point, float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    boots = [t[rng.integers(0, t.size, size=(int(reps), t.size))] for t in tasks]
    low, high = _bounds(_aggregate(boots, statistic, axis=1), confidence)
    return point, float(low), float(high)


def summarize(frame: pd.DataFrame, by: list[str], values: list[str], confidence: float = 0.95,
              reps: int = DEFAULT_REPS, seed: int = 0, method: str = "percentile",
              bounds: dict[str, tuple[float, float]] | None = None) -> pd.DataFrame:
    """Per group of ``by`` (NaN keys are a group, as in :func:`ebtl_core.analysis.metrics.aggregate`):
    for each of ``values`` the columns ``<v>_mean``, ``<v>_mean_low``, ``<v>_mean_high``, ``<v>_std``
    (ddof=1, as ``aggregate``), ``<v>_iqm``, ``<v>_iqm_low``, ``<v>_iqm_high``, then ``seeds`` (rows
    in the group). A drop-in richer ``aggregate``: the same groups, order and ``_mean``/``_std``/
    ``seeds`` columns. Every cell is :func:`interval` of that group's values with the same ``seed``,
    so adding or removing a group never changes another group's numbers. A value's NaNs are left out
    of its statistics (``seeds`` still counts the group's runs). ``bounds``: value -> the range its
    values lie in, which its intervals are cut to (as :func:`interval`'s)."""
    columns = [f"{v}_{s}" for v in values for s in ("mean", "mean_low", "mean_high", "std", "iqm", "iqm_low", "iqm_high")]
    g = frame.groupby(by, dropna=False)[values]

    def cells(sub: pd.DataFrame) -> pd.Series:
        row: dict[str, float] = {}
        for v in values:
            x = sub[v].to_numpy(dtype=float)
            cut = (bounds or {}).get(v)
            mean, m_lo, m_hi = interval(x, "mean", confidence, reps, seed, method, cut)
            point, i_lo, i_hi = interval(x, "iqm", confidence, reps, seed, method, cut)
            finite = _values(x)
            row.update({f"{v}_mean": mean, f"{v}_mean_low": m_lo, f"{v}_mean_high": m_hi,
                        f"{v}_std": float(finite.std(ddof=1)) if finite.size > 1 else float("nan"),
                        f"{v}_iqm": point, f"{v}_iqm_low": i_lo, f"{v}_iqm_high": i_hi})
        return pd.Series(row, index=columns, dtype=float)

    if frame.empty:
        return pd.DataFrame(columns=[*by, *columns, "seeds"])
    out = g.apply(cells)[columns]
    return out.join(g.size().rename("seeds")).reset_index()


def curve_band(curves, statistic: str = "mean", confidence: float = 0.95, reps: int = DEFAULT_REPS,
               seed: int = 0, method: str = "percentile",
               bounds: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-point ``statistic`` of learning curves (``curves``: [seeds, points], e.g. evaluation returns
    on a common step grid) with a percentile-bootstrap band: ``(point, low, high)``, arrays of length
    ``points``. A resample draws whole seeds (a seed's curve stays together), the same draws at every
    point, so point ``j`` equals :func:`interval` of ``curves[:, j]`` with the same ``seed``. A point
    with NaN values (a seed without that evaluation) is :func:`interval` of its other values; the
    bounds are NaN where fewer than two seeds have a value. ``method="t"``: each point's interval is
    :func:`interval`'s t interval. ``bounds``: the range every value lies in; the band is cut to it
    (as :func:`interval`'s)."""
    _check(statistic, confidence, reps, method)
    c = np.asarray(curves, dtype=float)
    if c.ndim == 1:
        c = c[:, None]
    if c.ndim != 2:
        raise ValueError(f"curves must be [seeds, points], not of shape {c.shape}")
    n, p = c.shape
    point = np.full(p, np.nan)
    low, high = np.full(p, np.nan), np.full(p, np.nan)
    if n == 0 or p == 0:
        return point, low, high
    holes = np.isnan(c).any(axis=0)
    whole = np.flatnonzero(~holes)
    if whole.size:
        point[whole] = _stat(c[:, whole], statistic, axis=0)
        if n > 1:
            idx = np.random.default_rng(seed).integers(0, n, size=(int(reps), n))
            step = max(1, _CHUNK_VALUES // (int(reps) * n))
            for start in range(0, whole.size, step):
                cols = whole[start:start + step]
                boot = _stat(c[:, cols][idx], statistic, axis=1)  # [reps, len(cols)]
                if method == "t":
                    half = _t_quantile(confidence, n - 1) * _se(c[:, cols], statistic, boot)
                    low[cols], high[cols] = point[cols] - half, point[cols] + half
                else:
                    low[cols], high[cols] = _bounds(boot, confidence)
    for j in np.flatnonzero(holes):
        point[j], low[j], high[j] = interval(c[:, j], statistic, confidence, reps, seed, method)
    if bounds is not None:   # NaN stays NaN (np.clip keeps it)
        low, high = np.clip(low, *bounds), np.clip(high, *bounds)
    return point, low, high


__all__ = ["STATISTICS", "METHODS", "SHARE", "DEFAULT_REPS", "iqm", "interval", "difference_interval", "stratified_interval",
           "summarize", "curve_band", "permutation_p", "auroc"]


def auroc(positive, negative) -> float:
    """Area under the ROC curve of a score that should be higher for ``positive`` than for
    ``negative`` values: P(X_pos > X_neg) + P(X_pos = X_neg) / 2, the Mann-Whitney U statistic over
    n_pos * n_neg (average ranks, so ties count a half). 0.5 = no separation, 1 = every positive
    above every negative. NaN when either side is empty (or all NaN). U is counted exactly: for
    each positive, the negatives below it plus half those equal to it, by binary search in the sorted
    negatives (5x faster than ranking the pooled values on millions of step scores)."""
    pos, neg = _values(positive), _values(negative)
    if pos.size == 0 or neg.size == 0:
        return float("nan")
    neg, pos = np.sort(neg), np.sort(pos)  # sorted queries: the searches walk memory in order
    below, not_above = np.searchsorted(neg, pos, "left"), np.searchsorted(neg, pos, "right")
    u = below.sum() + 0.5 * (not_above - below).sum()
    return float(u / (pos.size * neg.size))


def permutation_p(a, b, paired: bool = True, reps: int = 9999, seed: int = 0, floor: bool = False):
    """Two-sided p-value of "``a`` and ``b`` have the same mean" by a permutation test
    (``scipy.stats.permutation_test``, statistic mean(b) - mean(a), ``random_state=seed``).
    ``paired=True``: ``a[i]`` and ``b[i]`` are one seed's two runs, and a permutation swaps them
    within seeds (``permutation_type="samples"``; 2**n arrangements, enumerated exactly up to
    ``reps``); pairs with a NaN are dropped. ``paired=False``: the pooled values are relabelled
    (``"independent"``). NaN with fewer than two pairs (or values per side). With n seeds the
    smallest paired p-value is 2 / 2**n (0.25 at 3 seeds, 0.0625 at 5); ties raise it (a seed whose
    two values are equal changes nothing when swapped). ``floor=True``: ``(p, smallest)``, where
    ``smallest`` is the least p this test could give over these values in any arrangement, read off
    its own null distribution (the share of arrangements at either extreme, doubled)."""
    from scipy.stats import permutation_test

    if paired:
        x, y = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
        if x.size != y.size:
            raise ValueError(f"paired samples need as many values each, not {x.size} and {y.size}")
        keep = ~(np.isnan(x) | np.isnan(y))
        x, y = x[keep], y[keep]
        if x.size < 2:
            return float("nan")
    else:
        x, y = _values(a), _values(b)
        if x.size < 2 or y.size < 2:
            return float("nan")
    if np.all(np.concatenate([x, y]) == x[0]):
        return (1.0, 1.0) if floor else 1.0

    def statistic(u, v, axis):
        return np.mean(v, axis=axis) - np.mean(u, axis=axis)
    res = permutation_test((x, y), statistic, permutation_type="samples" if paired else "independent",
                           vectorized=True, n_resamples=int(reps), alternative="two-sided", random_state=seed)
    p = float(min(1.0, res.pvalue))
    if not floor:
        return p
    null = np.asarray(res.null_distribution, dtype=float)
    tol = 1e-12 * max(1.0, float(np.abs(null).max()))   # ties of the statistic up to rounding
    extreme = min(int((null >= null.max() - tol).sum()), int((null <= null.min() + tol).sum()))
    return p, float(min(1.0, 2.0 * extreme / null.size))
