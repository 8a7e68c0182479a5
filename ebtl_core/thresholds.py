"""The energy threshold tau = Quantile_q of a teacher's training-state scores, and the label-free
two-mode fit (tau and Ashman's D) that ``ebtl_auto`` gates on and every EBTL-family run records as
``separation`` (numpy only, so analysis can recompute either without the training stack)."""
from __future__ import annotations

import math

import numpy as np

EM_ITERATIONS = 50


def threshold(scores, q: float) -> float:
    """tau = Quantile_q of the teacher's training-state scores; q = -1 means guide in every state."""
    if q == -1:
        return float("-inf")
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"quantile q must be in [0, 1] or -1 (guide everywhere), got {q}")
    scores = np.asarray(scores, dtype=np.float64)
    if scores.size == 0:
        raise ValueError("cannot compute an energy threshold from zero scores")
    return float(np.quantile(scores, q))


def otsu(x: np.ndarray) -> float:
    """Otsu's threshold of a sample: the split of the sorted values that maximises the between-class
    variance, placed halfway between the two values it falls between."""
    s = np.sort(np.asarray(x, dtype=np.float64))
    m = len(s)
    k = np.arange(1, m)
    c = np.cumsum(s)[:-1]
    mu0, mu1 = c / k, (s.sum() - c) / (m - k)
    between = (k / m) * (1 - k / m) * (mu0 - mu1) ** 2
    i = int(np.argmax(between))
    return float((s[i] + s[i + 1]) / 2)


def two_modes(x: np.ndarray, iterations: int = EM_ITERATIONS) -> tuple[float, float]:
    """(tau, Ashman's D) of a two-component Gaussian mixture fitted to ``x`` by EM from Otsu's split.
    tau: where the weighted component densities are equal between the two means (Otsu's threshold
    when the fit collapses); D = |mu1 - mu2| sqrt(2 / (s1^2 + s2^2))."""
    x = np.asarray(x, dtype=np.float64)
    t0 = otsu(x)
    lo = x < t0
    if lo.all() or not lo.any():
        return t0, 0.0
    w = np.array([lo.mean(), 1 - lo.mean()])
    mu = np.array([x[lo].mean(), x[~lo].mean()])
    var = np.maximum(np.array([x[lo].var(), x[~lo].var()]), 1e-12)
    for _ in range(iterations):
        logp = -0.5 * ((x[:, None] - mu) ** 2 / var + np.log(2 * np.pi * var)) + np.log(np.maximum(w, 1e-300))
        r = np.exp(logp - logp.max(axis=1, keepdims=True))
        r /= r.sum(axis=1, keepdims=True)
        nk = r.sum(axis=0)
        if (nk < 1e-9).any():
            return t0, 0.0
        w = nk / len(x)
        mu = (r * x[:, None]).sum(axis=0) / nk
        var = np.maximum((r * (x[:, None] - mu) ** 2).sum(axis=0) / nk, 1e-12)
    d = float(abs(mu[1] - mu[0]) * math.sqrt(2.0 / (var[0] + var[1])))
    a, b = sorted(range(2), key=lambda j: mu[j])
    grid = np.linspace(mu[a], mu[b], 1025)

    def density(j):
        return w[j] * np.exp(-0.5 * (grid - mu[j]) ** 2 / var[j]) / math.sqrt(2 * math.pi * var[j])

    diff = density(a) - density(b)
    cross = np.flatnonzero(np.diff(np.sign(diff)) != 0)
    tau = float(grid[cross[0]] + grid[cross[0] + 1]) / 2 if len(cross) else t0
    return tau, d


def separation(scores, min_samples: int = 16) -> float:
    """Ashman's D of the two-mode fit to ``scores``: label-free, >= 2 reads as two modes with a clean
    gap; NaN below ``min_samples`` scores (too few to fit)."""
    x = np.asarray(scores, dtype=np.float64).reshape(-1)
    return two_modes(x)[1] if x.size >= min_samples else float("nan")
