"""EBTL (paper Algorithm 1): the teacher acts iff phi(s) >= tau and p < delta(t), p ~ U(0, 1)."""
from __future__ import annotations

import torch

from ebtl_core.energy import threshold
from ebtl_core.methods.base import Method, StepContext, linear_decay


class EBTL(Method):
    name = "ebtl"
    needs_teacher = True

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.q = self.quantile()
        self.tau = threshold(self.teacher.scores, self.q)

    def quantile(self) -> float:
        return self.config.q

    def delta(self, global_step: int) -> float:
        """delta(t) = max(0, delta0 - kappa t), reaching 0 at ``decay_fraction`` of training."""
        return linear_decay(self.config.delta0, global_step, self.config.decay_fraction * self.total_steps)

    def teacher_acts(self, ctx: StepContext):
        delta = self.delta(ctx.global_step)
        in_distribution = ctx.phi >= self.tau
        p = torch.rand(ctx.phi.shape[0], generator=ctx.generator).to(ctx.phi.device)
        guided = in_distribution & (p < delta)
        return guided, {"tau": self.tau, "delta": delta, "in_distribution": in_distribution}

    def metrics(self, global_step: int):
        return {"delta": self.delta(global_step), "tau": self.tau}
