"""Energy scores, thresholds and the energy-regularisation loss (paper section 4).

All functions take the network's RAW logits. ``Categorical(logits=...).logits`` is log-softmax
normalised, so its logsumexp is identically 0: never feed a distribution's logits here.
"""
from __future__ import annotations

import torch

from ebtl_core.thresholds import threshold  # noqa: F401  (tau: part of the energy rules)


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


def score_states(net, states, temperature: float, device) -> "np.ndarray":
    """phi of a batch of observations under ``net`` (no grad), as a numpy array."""
    with torch.no_grad():
        return energy_score(net.logits(torch.as_tensor(states, device=device)), temperature).cpu().numpy()


def energy_regularization_loss(
    phi_in: torch.Tensor, phi_out: torch.Tensor, m_in: float, m_out: float
) -> torch.Tensor:
    """L = E_in[max(0, m_in - phi)^2] + E_out[max(0, phi - m_out)^2] (paper 4.2, over phi = -E)."""
    loss_in = torch.clamp(m_in - phi_in, min=0).pow(2).mean()
    loss_out = torch.clamp(phi_out - m_out, min=0).pow(2).mean()
    return loss_in + loss_out


class EnergyRegularization:
    """The teacher's energy loss as a loss term of the PPO update (``methods.base.LossTerm``):
    lambda * L_energy over ``energy.batch`` states drawn per minibatch from the ID set (the ring's
    most recent ``in_frames``, fixed at the start of each update) and from the fixed OOD set.

    In ``ppo.ppo_update`` the drawn states ride along in the minibatch's forward (``extra_inputs``:
    the ID and OOD rows, as network inputs computed once per update); called without their logits
    (a population's update), ``extra_loss`` runs its own forward of them through ``net.logits``.
    The draws are the same either way: 2 ``randint`` per minibatch, ID first."""

    def __init__(self, cfg, net, ring, ood_states: torch.Tensor, generator: torch.Generator, device):
        self.cfg, self.net, self.ring, self.ood = cfg, net, ring, ood_states
        self.generator, self.device = generator, device
        self.ids = None
        self._ids_in = self._ood_in = None   # the ID and OOD sets as network inputs (extra_inputs)
        self._picked = False

    def needs_student_logits(self) -> bool:
        return False

    def begin_update(self, global_step: int) -> None:
        self.ids = self.ring.recent(self.cfg.in_frames)
        self._ids_in = None

    def _draw(self) -> tuple[torch.Tensor, torch.Tensor]:
        pick_in = torch.randint(len(self.ids), (self.cfg.batch,), generator=self.generator)
        pick_out = torch.randint(len(self.ood), (self.cfg.batch,), generator=self.generator)
        return pick_in, pick_out

    def extra_inputs(self, minibatch, global_step) -> torch.Tensor:
        """This minibatch's ID and OOD states (drawn now), as rows of ``net.inputs``."""
        if self._ids_in is None:
            self._ids_in = self.net.inputs(torch.as_tensor(self.ids, device=self.device))
        if self._ood_in is None:
            self._ood_in = self.net.inputs(self.ood)
        pick_in, pick_out = self._draw()
        self._picked = True
        return torch.cat([self._ids_in[pick_in.to(self.device)], self._ood_in[pick_out.to(self.device)]])

    def extra_loss(self, logits, minibatch, global_step, extra_logits=None):
        e = self.cfg
        if extra_logits is None:  # no ride in the update's forward: draw and run our own
            if self._picked:
                raise RuntimeError("EnergyRegularization: extra_inputs drew states whose logits did not come back")
            pick_in, pick_out = self._draw()
            phi_in = energy_score(self.net.logits(torch.as_tensor(self.ids[pick_in.numpy()], device=self.device)),
                                  e.temperature)
            phi_out = energy_score(self.net.logits(self.ood[pick_out]), e.temperature)
        else:
            self._picked = False
            phi_in, phi_out = energy_score(extra_logits, e.temperature).split(e.batch)
        return e.weight * energy_regularization_loss(phi_in, phi_out, e.m_in, e.m_out)
