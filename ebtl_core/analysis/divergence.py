"""Divergences between two samples of energy scores, over a shared histogram (paper appendix D)."""
from __future__ import annotations

import numpy as np

EPS = 1e-10


def histograms(a: np.ndarray, b: np.ndarray, bins: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Probability vectors of ``a`` and ``b`` over ``bins`` equal bins spanning both samples."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    lo, hi = min(a.min(), b.min()), max(a.max(), b.max())
    if hi <= lo:
        hi = lo + 1.0
    edges = np.linspace(lo, hi, bins + 1)
    p = np.histogram(a, edges)[0].astype(float)
    q = np.histogram(b, edges)[0].astype(float)
    return p / p.sum(), q / q.sum()


def kl(p: np.ndarray, q: np.ndarray) -> float:
    """KL(p || q), with EPS smoothing so empty bins of q stay finite."""
    p, q = p + EPS, q + EPS
    p, q = p / p.sum(), q / q.sum()
    return float(np.sum(p * np.log(p / q)))


def jensen_shannon(p: np.ndarray, q: np.ndarray) -> float:
    m = 0.5 * (p + q)
    return 0.5 * kl(p, m) + 0.5 * kl(q, m)


def total_variation(p: np.ndarray, q: np.ndarray) -> float:
    return float(0.5 * np.abs(p - q).sum())


def hellinger(p: np.ndarray, q: np.ndarray) -> float:
    return float(np.sqrt(0.5 * np.sum((np.sqrt(p) - np.sqrt(q)) ** 2)))


METRICS = {"jensen_shannon": jensen_shannon, "kullback_leibler": kl, "total_variation": total_variation,
           "hellinger": hellinger}


def divergences(a: np.ndarray, b: np.ndarray, bins: int = 50) -> dict[str, float]:
    p, q = histograms(a, b, bins)
    return {name: f(p, q) for name, f in METRICS.items()}
