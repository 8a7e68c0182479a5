"""Fine-tuning: the student starts as a copy of the teacher; the trunk (conv layers) stays frozen.

What is frozen is the network's ``encoder_parameters()``: the shared trunk, or for ``model.arch:
towers`` both towers' convs (only the two linear heads learn)."""
from __future__ import annotations

from typing import TYPE_CHECKING

from pydantic import Field

from ebtl_core.errors import RecipeError, RunError
from ebtl_core.methods.base import Method, MethodConfig, Teacher

if TYPE_CHECKING:  # pragma: no cover
    from ebtl_core.nets import ActorCritic


class FineTuneConfig(MethodConfig):
    freeze_trunk: bool = Field(True, description="freeze the trunk (conv layers; both conv towers for model.arch towers), as the paper's baseline does")


class FineTune(Method):
    name = "finetune"
    help = "fine-tuning: the student starts as the teacher, trunk frozen"
    order = 2
    needs_teacher = True
    Config = FineTuneConfig

    def teacher_in_use(self, global_step: int) -> bool:
        return False  # the teacher only gives the student its start

    @classmethod
    def teacher_mismatch(cls, student: ActorCritic, teacher: Teacher) -> str | None:
        from ebtl_core.nets import weights_mismatch
        problem = weights_mismatch(student, teacher.net)
        if problem is None:
            return None
        return (f"fine-tuning starts the student as a copy of teacher run {teacher.run_id}, but the teacher's "
                f"network (model.arch {teacher.net.arch}) does not fit the student's (model.arch {student.arch}): "
                f"{problem}; use a teacher trained with the student's model settings")

    def init_student(self, student: ActorCritic) -> None:
        problem = self.teacher_mismatch(student, self.teacher)
        if problem is not None:  # torch's own error is a page of key names
            raise RunError(problem)
        student.load_state_dict(self.teacher.net.state_dict())
        if self.config.freeze_trunk:
            frozen = student.encoder_parameters()
            if not frozen:
                raise RecipeError(f"transfer.finetune.freeze_trunk: the student's network (model.arch "
                                  f"{student.arch}) has no trunk to freeze; set it to false")
            for p in frozen:
                p.requires_grad_(False)
