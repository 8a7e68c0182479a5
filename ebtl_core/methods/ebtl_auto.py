"""EBTL with a threshold it finds itself (``ebtl_auto``): no energy quantile q to choose.

The rule (docs/algorithm.md, "EBTL without a threshold"):

- a window of the teacher's energy scores of the student's own recent states (the last ``window``
  scores the rollout saw, all env copies) is kept;
- every ``every`` env steps, once the window holds ``min_samples`` scores, a two-component Gaussian
  mixture is fitted to it (EM started from Otsu's split, a fixed number of iterations: deterministic);
  ``separation`` is Ashman's D of the two components, |mu1 - mu2| sqrt(2 / (s1^2 + s2^2));
  tau is the boundary between them (where the two weighted densities are equal, between the means);
- the teacher acts iff the scores separate (D >= ``min_separation``, 2 by convention: two modes
  with a clean gap), phi(s) >= tau, and p < delta(t), p ~ U(0, 1): EBTL's decay schedule and its
  off-policy correction unchanged. Before the first estimate, or while D is below the bar, nobody is
  guided: the gate only opens where the energy can tell familiar from unfamiliar states.

tau and delta are recorded per step as EBTL records them (tau NaN before the first estimate);
``auto_tau``, ``auto_separation`` and ``auto_gate`` per update. The window and the estimate are part
of the checkpoint, so a resumed run gives the uninterrupted run's rows.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from pydantic import Field

from ebtl_core.lazy import lazy_module
from ebtl_core.methods.base import Method, linear_decay

if TYPE_CHECKING:  # pragma: no cover
    import torch
else:  # torch on first use: recipe validation imports the methods' configs without it
    torch = lazy_module("torch", globals())
from ebtl_core.methods.ebtl import GuidanceConfig, RolloutScores
from ebtl_core.thresholds import otsu, two_modes  # noqa: F401  (the rule's fit; tests import it here)


class AutoConfig(GuidanceConfig):
    window: int = Field(4096, ge=64, le=1_000_000, description="recent teacher energy scores of the student's states the fit sees")
    every: int = Field(2048, ge=1, description="env steps between re-estimates of tau and the separation")
    min_samples: int = Field(512, ge=16, description="scores the window needs before the first estimate")
    min_separation: float = Field(2.0, ge=0, description="Ashman's D below which the scores count as one mode: no guidance")


class EBTLAuto(Method):
    name = "ebtl_auto"
    help = "EBTL without q: tau from a two-mode fit to the student's recent energy scores; guides only while they separate"
    order = 6
    needs_teacher = True
    Config = AutoConfig

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.scores = torch.zeros(self.config.window, dtype=torch.float32)
        self.count = 0                  # scores seen so far (the window holds the last `window`)
        self.tau = float("nan")
        self.separation = 0.0
        self.next_estimate = 0
        self.rollout_scores = RolloutScores()

    def delta(self, global_step: int) -> float:
        return linear_decay(self.config.delta0, global_step, self.config.decay_fraction * self.total_steps)

    def gate_open(self) -> bool:
        return self.tau == self.tau and self.separation >= self.config.min_separation

    def _remember(self, phi: torch.Tensor) -> None:
        """Add this step's scores to the ring buffer (slot = running count mod window)."""
        values = phi.detach().to("cpu", torch.float32).reshape(-1)[-self.config.window:]
        slots = (self.count + torch.arange(len(values))) % self.config.window
        self.scores[slots] = values
        self.count += int(phi.numel())

    def _estimate(self, global_step: int) -> None:
        cfg = self.config
        if global_step < self.next_estimate or self.count < cfg.min_samples:
            return
        window = self.scores[:min(self.count, cfg.window)].numpy()
        self.tau, self.separation = two_modes(window)
        self.next_estimate = global_step - global_step % cfg.every + cfg.every

    def teacher_acts(self, ctx):
        delta = self.delta(ctx.global_step)
        n = ctx.episode_step.shape[0]
        p = torch.rand(n, generator=ctx.generator)  # drawn on every step, as EBTL does
        if ctx.phi is None:
            return torch.zeros(n, dtype=torch.bool), {}
        self._remember(ctx.phi)
        self.rollout_scores.add(ctx.phi)
        self._estimate(ctx.global_step)
        in_distribution = ctx.phi >= self.tau if self.tau == self.tau else torch.zeros(n, dtype=torch.bool, device=ctx.phi.device)
        guided = in_distribution & (p.to(ctx.phi.device) < delta) if self.gate_open() else torch.zeros_like(in_distribution)
        return guided, {"tau": self.tau, "delta": delta, "in_distribution": in_distribution}

    def teacher_in_use(self, global_step: int) -> bool:
        return self.delta(global_step) > 0

    def metrics(self, global_step: int):
        return {"delta": self.delta(global_step), "auto_tau": self.tau, "auto_separation": self.separation,
                "auto_gate": float(self.gate_open()), "separation": self.rollout_scores.separation()}

    def state_dict(self) -> dict:
        return {"scores": self.scores.clone(), "count": self.count, "tau": self.tau, "separation": self.separation,
                "next_estimate": self.next_estimate}

    def load_state_dict(self, state: dict) -> None:
        self.scores = state["scores"].clone()
        self.count, self.tau = int(state["count"]), float(state["tau"])
        self.separation, self.next_estimate = float(state["separation"]), int(state["next_estimate"])
