"""Fine-tuning: the student starts as a copy of the teacher; the trunk (conv layers) stays frozen."""
from __future__ import annotations

from ebtl_core.methods.base import Method
from ebtl_core.nets import ActorCritic


class FineTune(Method):
    name = "finetune"
    needs_teacher = True

    def init_student(self, student: ActorCritic) -> None:
        student.load_state_dict(self.teacher.net.state_dict())
        if self.config.freeze_trunk:
            for p in student.trunk.parameters():
                p.requires_grad_(False)
