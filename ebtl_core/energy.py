"""Energy scores, thresholds and the energy-regularisation loss (paper section 4).

All functions take the network's RAW logits. ``Categorical(logits=...).logits`` is log-softmax
normalised, so its logsumexp is identically 0: never feed a distribution's logits here.
"""
from __future__ import annotations

import numpy as np
import torch


def free_energy(logits: torch.Tensor, temperature: float = 1.0, mask: torch.Tensor | None = None) -> torch.Tensor:
    """E(s) = -T logsumexp(f(s)/T) over the last dim. With ``mask``, invalid actions are left out."""
    if temperature <= 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    scaled = logits / temperature
    if mask is not None:
        scaled = scaled.masked_fill(~mask, float("-inf"))
    return -temperature * torch.logsumexp(scaled, dim=-1)


def energy_score(logits: torch.Tensor, temperature: float = 1.0, mask: torch.Tensor | None = None) -> torch.Tensor:
    """phi(s) = -E(s) = T logsumexp(f(s)/T); higher means more familiar to the network."""
    return -free_energy(logits, temperature, mask)


def threshold(scores: np.ndarray | torch.Tensor, q: float) -> float:
    """tau = Quantile_q of the teacher's training-state scores; q = -1 means guide in every state."""
    if q == -1:
        return float("-inf")
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"quantile q must be in [0, 1] or -1 (guide everywhere), got {q}")
    scores = np.asarray(scores, dtype=np.float64)
    if scores.size == 0:
        raise ValueError("cannot compute an energy threshold from zero scores")
    return float(np.quantile(scores, q))


def energy_regularization_loss(
    phi_in: torch.Tensor, phi_out: torch.Tensor, m_in: float, m_out: float
) -> torch.Tensor:
    """L = E_in[max(0, m_in - phi)^2] + E_out[max(0, phi - m_out)^2] (paper 4.2, over phi = -E)."""
    loss_in = torch.clamp(m_in - phi_in, min=0).pow(2).mean()
    loss_out = torch.clamp(phi_out - m_out, min=0).pow(2).mean()
    return loss_in + loss_out
