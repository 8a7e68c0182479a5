"""The one small protocol every transfer method implements.

The rollout asks a method three things: in which states the teacher acts (``teacher_acts``), what
to add to the PPO loss (``extra_loss``) and how to start the student (``init_student``). Everything
else (sampling both policies, the behaviour log-prob, the per-step records) is shared, so the
off-policy correction is the same for every method that lets the teacher act.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ebtl_core.nets import ActorCritic


@dataclass
class Teacher:
    """A frozen teacher: its network, its tau, and the settings its energy score is computed with."""

    net: ActorCritic
    scores: np.ndarray          # phi of the teacher's own training states
    temperature: float = 1.0
    masked: bool = False
    run_id: int | None = None
    step: int | None = None

    def __post_init__(self):
        self.net.eval()
        for p in self.net.parameters():
            p.requires_grad_(False)


@dataclass
class StepContext:
    """What a method may look at when deciding guidance for one batched step."""

    global_step: int                # env steps so far (all copies)
    total_steps: int                # the run's budget
    episode_step: torch.Tensor      # [N] step index of the current state within its episode
    phi: torch.Tensor | None        # [N] teacher energy score (None without a teacher)
    generator: torch.Generator      # the run's seeded generator (guidance draws)


def linear_decay(start: float, global_step: int, zero_at: float) -> float:
    """max(0, start - kappa t) with kappa chosen so the value reaches 0 at ``zero_at`` env steps."""
    if zero_at <= 0:
        return 0.0
    return max(0.0, start * (1.0 - global_step / zero_at))


class Method:
    """No transfer: plain PPO. Subclasses override what they change."""

    name = "none"
    needs_teacher = False

    def __init__(self, config: Any = None, teacher: Teacher | None = None, total_steps: int = 1,
                 episode_limit: int = 100):
        if self.needs_teacher and teacher is None:
            raise ValueError(f"method {self.name!r} needs a teacher")
        self.config = config
        self.teacher = teacher
        self.total_steps = total_steps
        self.episode_limit = episode_limit

    # -- how to start the student
    def init_student(self, student: ActorCritic) -> None:
        pass

    # -- how to act: a bool mask of copies where the teacher acts, plus fields for the step records
    def teacher_acts(self, ctx: StepContext) -> tuple[torch.Tensor, dict[str, Any]]:
        n = ctx.episode_step.shape[0]
        return torch.zeros(n, dtype=torch.bool), {}

    # -- what to add to the loss (minibatch dict holds observation, action_mask, ...; logits are the student's, with grad)
    def extra_loss(self, logits: torch.Tensor, minibatch: dict[str, torch.Tensor], global_step: int) -> torch.Tensor | None:
        return None

    def needs_student_logits(self) -> bool:
        """True when ``extra_loss`` needs a forward pass of the student in the update."""
        return False

    # -- evaluation hook (JSRL's curriculum) and resumable state
    def on_evaluation(self, global_step: int, mean_return: float) -> None:
        pass

    def metrics(self, global_step: int) -> dict[str, float]:
        """Scalars worth logging once per update (e.g. the guidance probability)."""
        return {}

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass
