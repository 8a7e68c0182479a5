"""EBTL (paper Algorithm 1): the teacher acts iff phi(s) >= tau and p < delta(t), p ~ U(0, 1)."""
from __future__ import annotations

from typing import TYPE_CHECKING

from pydantic import Field, field_validator

from ebtl_core.lazy import lazy_module
from ebtl_core.methods.base import Method, MethodConfig, StepContext, linear_decay
from ebtl_core.thresholds import separation, threshold  # numpy only (energy.threshold is this one)

if TYPE_CHECKING:  # pragma: no cover
    import torch
else:  # torch on first use: recipe validation imports the methods' configs without it
    torch = lazy_module("torch", globals())


class RolloutScores:
    """The teacher's scores of one rollout's states, for the per-update ``separation`` metric every
    EBTL-family run records: Ashman's D of their two-mode fit (label-free: whether the energy can
    tell two kinds of state apart at all, which a fixed q cannot say). Emptied at each update, so a
    resumed run (checkpoints fall between updates) gives the same values."""

    def __init__(self):
        self.parts: list[torch.Tensor] = []

    def add(self, phi: torch.Tensor) -> None:
        self.parts.append(phi.detach())

    def separation(self) -> float:
        parts, self.parts = self.parts, []
        return separation(torch.cat(parts).cpu().numpy()) if parts else float("nan")


class GuidanceConfig(MethodConfig):
    """The decaying guidance probability delta(t) = max(0, delta0 - kappa t)."""

    delta0: float = Field(1.0, ge=0, le=1, description="initial guidance probability")
    decay_fraction: float = Field(0.5, gt=0, le=1, description="fraction of training at which delta reaches 0")


class EBTLConfig(GuidanceConfig):
    q: float = Field(0.2, description="energy quantile for tau; -1 = guide in every state")

    @field_validator("q")
    @classmethod
    def _q(cls, v: float) -> float:
        if v != -1 and not 0 <= v <= 1:
            raise ValueError("q must be in [0, 1] or -1 (guide in every state)")
        return v


class EBTL(Method):
    name = "ebtl"
    help = "energy-based transfer: the teacher acts only where its energy score says it knows the state"
    order = 5
    needs_teacher = True
    Config = EBTLConfig

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.q = self.quantile()
        self.tau = threshold(self.teacher.scores, self.q)
        self.rollout_scores = RolloutScores()

    def quantile(self) -> float:
        return self.config.q

    def delta(self, global_step: int) -> float:
        """delta(t) = max(0, delta0 - kappa t), reaching 0 at ``decay_fraction`` of training."""
        return linear_decay(self.config.delta0, global_step, self.config.decay_fraction * self.total_steps)

    def teacher_acts(self, ctx: StepContext):
        delta = self.delta(ctx.global_step)
        n = ctx.episode_step.shape[0]
        # p is drawn on every step, also once delta is 0 and the rollout skips the teacher (phi None),
        # so the run's random stream never depends on whether the teacher ran
        p = torch.rand(n, generator=ctx.generator)
        if ctx.phi is None:
            return torch.zeros(n, dtype=torch.bool), {}
        self.rollout_scores.add(ctx.phi)
        in_distribution = ctx.phi >= self.tau
        guided = in_distribution & (p.to(ctx.phi.device) < delta)
        return guided, {"tau": self.tau, "delta": delta, "in_distribution": in_distribution}

    def teacher_in_use(self, global_step: int) -> bool:
        return self.delta(global_step) > 0  # delta only decays: once 0, no later step can be guided

    def metrics(self, global_step: int):
        return {"delta": self.delta(global_step), "tau": self.tau, "separation": self.rollout_scores.separation()}

    def run_fields(self) -> dict:
        return {"quantile": self.q, "tau": self.tau}
