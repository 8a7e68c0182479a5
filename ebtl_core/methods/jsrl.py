"""JumpStart RL (Uchendu et al. 2023): the teacher (guide policy) acts for the first h steps of
every episode, and h shrinks over training.

Two schedules (``transfer.jsrl.schedule``):
* ``curriculum`` (the JSRL paper's rule): h starts at h0 and goes down through ``stages`` equal
  stages to 0. After every evaluation of the *combined* policy (the guide for the first h steps,
  then the student; ``eval_guidance``), the mean of the last ``window`` such returns is compared with
  the best mean so far: h moves to the next stage while that mean holds at least the best minus
  ``tolerance`` x |best|, i.e. it advances while performance holds. The best is kept across stages
  (never reset) and raised whenever a mean beats it.
* ``linear``: h(t) = h0 * max(0, 1 - t / (decay_fraction * budget)), rounded down.
"""
from __future__ import annotations

import math
import warnings
from typing import TYPE_CHECKING, Literal

from pydantic import Field, model_validator

from ebtl_core.lazy import lazy_module
from ebtl_core.methods.base import Method, MethodConfig, StepContext

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np
else:  # numpy on first use: recipe validation imports the methods' configs without it
    np = lazy_module("numpy", globals(), "np")


class JSRLConfig(MethodConfig):
    schedule: Literal["curriculum", "linear"] = Field("curriculum", description="curriculum: the next, shorter h while the combined policy's moving-average return holds; linear: h falls linearly")
    h0: int | None = Field(None, ge=0, description="initial guide horizon (None: the env's episode limit)")
    stages: int = Field(10, ge=1, description="curriculum stages from h0 down to 0")
    window: int = Field(2, ge=1, description="combined-policy evaluations in the moving average")
    tolerance: float = Field(0.05, ge=0, description="relative drop below the best moving average that still counts as holding")
    decay_fraction: float = Field(0.5, gt=0, le=1, description="linear: fraction of training at which h reaches 0")

    @model_validator(mode="before")
    @classmethod
    def _legacy_patience(cls, data):
        if isinstance(data, dict) and "patience" in data:
            data = dict(data)
            patience = data.pop("patience")
            data.setdefault("window", patience)
            warnings.warn("transfer.jsrl.patience belonged to the first release's (wrong) curriculum rule; it is read "
                          "as transfer.jsrl.window, the moving-average window", DeprecationWarning, stacklevel=2)
        return data


def advance(window: list[float], best: float, tolerated: float, cfg: JSRLConfig) -> tuple[bool, float, float]:
    """The JSRL rule for one full window of combined-policy returns: (advance?, new best, new
    tolerated). The first full window only sets the best."""
    mean = float(np.mean(window))
    move = math.isfinite(best) and mean >= tolerated
    if not math.isfinite(best) or mean >= best:
        best, tolerated = mean, mean - cfg.tolerance * abs(mean)
    return move, best, tolerated


class JumpStart(Method):
    name = "jsrl"
    help = "JumpStart RL: the teacher plays the first h steps of each episode, h shrinking"
    order = 4
    needs_teacher = True
    Config = JSRLConfig

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        cfg = self.config
        self.h0 = cfg.h0 if cfg.h0 is not None else self.episode_limit
        self.stage = 0
        self.best = -math.inf
        self.tolerated = -math.inf
        self.returns: list[float] = []  # the last `window` combined-policy evaluation returns
        self.global_step = 0

    def horizon(self, global_step: int) -> int:
        cfg = self.config
        if cfg.schedule == "linear":
            frac = max(0.0, 1.0 - global_step / (cfg.decay_fraction * self.total_steps))
            return int(math.floor(self.h0 * frac))
        return int(round(self.h0 * (1 - self.stage / cfg.stages)))

    def teacher_acts(self, ctx: StepContext):
        return ctx.episode_step < self.horizon(ctx.global_step), {}

    def teacher_in_use(self, global_step: int) -> bool:
        # h only shrinks (the stage only advances, between rollouts; the linear schedule decays)
        return self.horizon(global_step) > 0

    def eval_guidance(self, global_step: int):
        """The curriculum is judged on the combined policy: the guide acts where this mask says."""
        if self.config.schedule != "curriculum":
            return None
        h = self.horizon(global_step)
        return lambda episode_step: np.asarray(episode_step) < h

    def on_guided_evaluation(self, global_step: int, mean_return: float) -> None:
        cfg = self.config
        if self.stage >= cfg.stages:
            return
        self.returns = (self.returns + [float(mean_return)])[-cfg.window:]
        if len(self.returns) < cfg.window:
            return
        move, self.best, self.tolerated = advance(self.returns, self.best, self.tolerated, cfg)
        if move:
            self.stage += 1

    def metrics(self, global_step: int):
        return {"jsrl_h": float(self.horizon(global_step)), "jsrl_stage": float(self.stage)}

    def state_dict(self) -> dict:
        return {"stage": self.stage, "best": self.best, "tolerated": self.tolerated, "returns": list(self.returns)}

    def load_state_dict(self, state: dict) -> None:
        self.stage, self.best = int(state["stage"]), float(state["best"])
        self.tolerated, self.returns = float(state["tolerated"]), [float(x) for x in state["returns"]]
