"""The one small protocol every transfer method implements, and the loss-term extension point.

The rollout asks a method three things: in which states the teacher acts (``teacher_acts``), what
to add to the PPO loss (``extra_loss``) and how to start the student (``init_student``). Everything
else (sampling both policies, the behaviour log-prob, the per-step records) is shared, so the
off-policy correction is the same for every method that lets the teacher act.

A method is a plugin: defining a ``Method`` subclass with a ``name`` registers it (see
``registry.py``), with its recipe section ``transfer.<name>`` (its ``Config`` class), its one-line
``help`` and its ``order`` in tables. A new method is one file; nothing else needs to change.

Importing a method module imports no torch (``ebtl_core.lazy``: torch on first use), so validating a
recipe, which needs every method's ``Config``, stays light (``ebtl study status``); a method module
keeps torch, numerical code and networks out of its top level the same way.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

from pydantic import BaseModel, ConfigDict

from ebtl_core.lazy import lazy_module
from ebtl_core.methods import registry

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np
    import torch

    from ebtl_core.nets import ActorCritic
else:  # torch on first use: recipe validation (a method's Config) needs none of it
    torch = lazy_module("torch", globals())


class MethodConfig(BaseModel):
    """A method's own recipe section ``transfer.<name>`` (subclass it; every field with a default)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


@dataclass
class Teacher:
    """A frozen teacher: its network, its tau, and the settings its energy score is computed with."""

    net: ActorCritic
    scores: np.ndarray          # phi of the teacher's own training states
    temperature: float = 1.0   # phi over the raw logits of every action (energy.masked is refused)
    run_id: int | None = None
    step: int | None = None
    obs_shape: tuple | None = None  # what the network was trained on
    num_actions: int | None = None
    env_label: str | None = None    # the teacher run's env (its source task)
    name: str | None = None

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
    phi: torch.Tensor | None        # [N] teacher energy score (None without a teacher, or when the rollout
                                    # skips it: see Method.teacher_in_use)
    generator: torch.Generator      # the run's seeded generator (guidance draws)


def linear_decay(start: float, global_step: int, zero_at: float) -> float:
    """max(0, start - kappa t) with kappa chosen so the value reaches 0 at ``zero_at`` env steps."""
    if zero_at <= 0:
        return 0.0
    return max(0.0, start * (1.0 - global_step / zero_at))


class LossTerm:
    """What the PPO update adds to its loss, per minibatch. Methods are loss terms (KSRL adds one);
    so is a teacher's energy regularisation (``energy.EnergyRegularization``)."""

    def needs_student_logits(self) -> bool:
        """True when ``extra_loss`` needs a forward pass of the student in the update."""
        return False

    def begin_update(self, global_step: int) -> None:
        """Called once before each update's minibatches (after the batch was collected)."""

    def extra_inputs(self, minibatch: dict[str, torch.Tensor], global_step: int) -> torch.Tensor | None:
        """Rows of network inputs (``ActorCritic.inputs`` of observations) whose student logits this
        term's loss needs besides the minibatch's, or None. The update runs them through the same
        forward as the minibatch (one forward and backward, not one per term) and hands their
        logits to ``extra_loss`` as ``extra_logits``."""
        return None

    def extra_loss(self, logits: torch.Tensor | None, minibatch: dict[str, torch.Tensor], global_step: int) -> torch.Tensor | None:
        """A scalar to add to the minibatch loss, or None. ``logits`` are the student's (with grad)
        when ``needs_student_logits()``, else None. A term whose ``extra_inputs`` gave rows is
        called with ``extra_logits=`` their logits (with grad) as well."""
        return None


class Method(LossTerm):
    """No transfer: plain PPO. Subclasses override what they change."""

    name: ClassVar[str] = "none"
    help: ClassVar[str] = "no transfer: plain PPO on the target task"
    order: ClassVar[int] = 0            # place in tables and legends: built-ins 0-5; a method that sets no
                                        # order of its own goes after them (the registry reads a class's own)
    #: per-step record fields this method returns from ``teacher_acts`` besides tau / delta /
    #: in_distribution, by name and kind ("f" float, "i" integer, "b" flag): each becomes a column of
    #: its runs' step records (``store.steps(run, [name])``); names must not be the standard columns'
    step_fields: ClassVar[dict[str, str]] = {}
    needs_teacher: ClassVar[bool] = False
    Config: ClassVar[type[MethodConfig]] = MethodConfig

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        from ebtl_core.store.models import STEP_COLUMNS
        bad = sorted(k for k, kind in cls.step_fields.items() if k in STEP_COLUMNS or kind not in ("f", "i", "b")
                     or not k.isidentifier())
        if bad:
            raise TypeError(f"method {cls.__name__}: step_fields {bad}: a field needs an identifier name that is not a "
                            f"standard step column, and a kind 'f', 'i' or 'b'")
        if "name" in cls.__dict__:  # a subclass that names itself is a method of its own
            registry.register(cls)

    def __init__(self, config: Any = None, teacher: Teacher | None = None, total_steps: int = 1,
                 episode_limit: int = 100):
        if self.needs_teacher and teacher is None:
            raise ValueError(f"method {self.name!r} needs a teacher")
        self.config = config if config is not None else self.Config()  # this method's own section
        self.teacher = teacher
        self.total_steps = total_steps
        self.episode_limit = episode_limit

    # -- whether a teacher fits this method, asked before any run row exists (a one-line refusal)
    @classmethod
    def teacher_mismatch(cls, student: ActorCritic, teacher: Teacher) -> str | None:
        """Why ``teacher`` cannot serve this method for a student built as ``student`` (None: it can).
        Methods that only read the teacher's logits accept any network."""
        return None

    # -- how to start the student
    def init_student(self, student: ActorCritic) -> None:
        pass

    # -- how to act: a bool mask of copies where the teacher acts, plus fields for the step records
    def teacher_acts(self, ctx: StepContext) -> tuple[torch.Tensor, dict[str, Any]]:
        n = ctx.episode_step.shape[0]
        return torch.zeros(n, dtype=torch.bool), {}

    def teacher_in_use(self, global_step: int) -> bool:
        """Whether the rollout that starts at ``global_step`` needs the teacher's forward pass for this
        method: the teacher may still act there, or the update reads ``teacher_logp``. Once False it
        must stay False for every later step (the schedules only decay). When it is False and no step
        is recorded, the rollout skips the teacher and calls ``teacher_acts`` with ``ctx.phi=None``:
        the method must then guide nowhere and draw the same random numbers as it would otherwise.

        Default: a method that asks for a teacher (``needs_teacher``) or decides where it acts
        (overrides ``teacher_acts``) is assumed to need it on every step."""
        return self.needs_teacher or type(self).teacher_acts is not Method.teacher_acts

    # -- what to add to the loss: LossTerm.extra_loss (the minibatch holds observation, action_mask,
    #    teacher_logp, ...)

    # -- evaluation hook (JSRL's curriculum) and resumable state
    def on_evaluation(self, global_step: int, mean_return: float) -> None:
        pass

    def eval_guidance(self, global_step: int):
        """None, or a function of the episode step (array) -> where the teacher acts in an extra
        evaluation of the combined policy (JSRL's curriculum is judged on it)."""
        return None

    def on_guided_evaluation(self, global_step: int, mean_return: float) -> None:
        """The combined policy's mean evaluation return (only for methods with ``eval_guidance``)."""

    def metrics(self, global_step: int) -> dict[str, float]:
        """Scalars worth logging once per update (e.g. the guidance probability)."""
        return {}

    def run_fields(self) -> dict[str, float]:
        """Run-level fields the store keeps for analysis (EBTL: its resolved quantile and tau)."""
        return {}

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass


registry.register(Method)
