"""Kickstarting (Schmitt et al. 2018): PPO plus w(t) H(pi_T || pi_S), with w decaying linearly to 0.

The teacher never acts; its (masked) log-probs are stored by the rollout while the weight is above 0
(once it is 0, and no step is recorded, the rollout skips the teacher), so the loss needs no extra
teacher forward pass."""
from __future__ import annotations

from typing import TYPE_CHECKING

from pydantic import Field

from ebtl_core.lazy import lazy_module
from ebtl_core.methods.base import Method, MethodConfig, linear_decay

if TYPE_CHECKING:  # pragma: no cover
    import torch
else:  # torch on first use: recipe validation imports the methods' configs without it
    torch = lazy_module("torch", globals())


def cross_entropy(teacher_logp: torch.Tensor, student_logp: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """H(pi_T || pi_S) = -sum_a pi_T(a) log pi_S(a) over valid actions, averaged over states."""
    terms = torch.where(mask, teacher_logp.exp() * student_logp, torch.zeros_like(student_logp))
    return -terms.sum(-1).mean()


class KSRLConfig(MethodConfig):
    weight0: float = Field(1.0, ge=0, description="initial weight of H(pi_T || pi_S)")
    decay_fraction: float = Field(0.5, gt=0, le=1, description="fraction of training at which the weight reaches 0")


class Kickstarting(Method):
    name = "ksrl"
    help = "kickstarting: a decaying cross-entropy to the teacher's policy in the loss"
    order = 3
    needs_teacher = True
    Config = KSRLConfig
    update_step = 0  # the global step of the update in progress (begin_update)

    def weight(self, global_step: int) -> float:
        cfg = self.config
        return linear_decay(cfg.weight0, global_step, cfg.decay_fraction * self.total_steps)

    def begin_update(self, global_step: int) -> None:
        self.update_step = global_step

    def needs_student_logits(self) -> bool:
        # once the weight is 0 the term adds nothing: no student forward pass for it
        return self.weight(self.update_step) > 0

    def teacher_in_use(self, global_step: int) -> bool:
        return self.weight(global_step) > 0  # the teacher never acts; its log-probs serve the loss only

    def extra_loss(self, logits, minibatch, global_step):
        w = self.weight(global_step)
        if w == 0.0:
            return None
        mask = minibatch["action_mask"]
        from ebtl_core.nets import masked_log_probs
        return w * cross_entropy(minibatch["teacher_logp"], masked_log_probs(logits, mask), mask)

    def metrics(self, global_step: int):
        return {"ksrl_weight": self.weight(global_step)}
