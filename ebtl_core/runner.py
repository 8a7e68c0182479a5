"""The training loop of one run: build env, nets, method and PPO from a validated recipe; collect,
update, evaluate, checkpoint; record everything in the store; continue from a checkpoint.

Creating, naming and resuming runs, and loading teachers, are use cases (``ebtl_core.runs``); this
module only trains.

Consistency under interruption: step/episode/metric rows are written at update boundaries, a
checkpoint is written to a temporary file and renamed before its row is added, and a resumed run
first deletes every row after its checkpoint's step, so no row is ever duplicated or orphaned.
"""
from __future__ import annotations

import contextlib
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ebtl_core import checkpoints
from ebtl_core.energy import EnergyRegularization, score_states
from ebtl_core.envs import episode_limit, family, make_env
from ebtl_core.provenance import git_dirty, git_revision, numeric_platform
from ebtl_core.errors import RunError  # noqa: F401  (re-exported: runner errors are RunErrors)
from ebtl_core.evaluation import EVAL_SEED_OFFSET, evaluate
from ebtl_core.methods import Method, Teacher, get
from ebtl_core.nets import ActorCritic, build_actor_critic, tanh_saturation
from ebtl_core.ppo import PPOLoss, gae, make_optimizer, ppo_update, restore_optimizer
from ebtl_core.recipe import Recipe
from ebtl_core.rollout import Collector, EnvCursor
from ebtl_core.states import StateRing, ood_set

#: the metric a finished teacher records: its policy head's tanh saturation (``nets.tanh_saturation``)
HEAD_SATURATION = "policy_head_saturation"


def build_net(recipe: Recipe, obs_shape, num_actions) -> ActorCritic:
    """The recipe's actor-critic (``model.arch: auto`` = the env family's default network)."""
    m = recipe.model
    arch = family(recipe.env).default_arch if m.arch == "auto" else m.arch
    return build_actor_critic(arch, tuple(obs_shape), num_actions, m.hidden, tuple(m.trunk_hidden))


@contextlib.contextmanager
def stop_signals(target):
    """First Ctrl-C (or SIGTERM, as batch schedulers send) calls ``target.request_stop()``: the loop
    stops at the next update boundary, checkpoints and marks the run interrupted. A second signal
    (``target.stop_requested`` already set): stop at once. Handlers only in the main thread; the
    previous ones come back afterwards."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        if not stop_cause:
            stop_cause.append("interrupted by the user (Ctrl-C)" if signum == signal.SIGINT else "stopped by SIGTERM")
        if target.stop_requested:
            raise KeyboardInterrupt
        target.request_stop()
    stop_cause.clear()
    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)
        stop_cause.clear()


#: why the run is being stopped, as its error says ("interrupted by the user (Ctrl-C)", "stopped by
#: SIGTERM"); whoever sends the signal may say better first (``set_stop_cause``: a study worker whose
#: coordinator is gone). Empty: a Ctrl-C that reached Python as KeyboardInterrupt.
stop_cause: list[str] = []


def set_stop_cause(text: str) -> None:
    """Say why the next stop signal comes (before sending it)."""
    stop_cause[:] = [text]


def interrupted_reason() -> str:
    return stop_cause[0] if stop_cause else "interrupted by the user (Ctrl-C)"


@dataclass
class Progress:
    step: int
    total: int
    steps_per_s: float
    recent_return: float | None
    last_eval: dict | None = None
    extra: dict = field(default_factory=dict)


class Runner:
    def __init__(self, recipe: Recipe, store, run_id: int, artifacts: Path | None = None, device: str = "cpu",
                 teacher: Teacher | None = None, on_progress: Callable[[Progress], None] | None = None,
                 on_notice: Callable[[str], None] | None = None, env_on_device: bool | None = None):
        self.recipe, self.store, self.run_id = recipe, store, run_id
        self.dir = Path(artifacts) / f"run-{run_id}" if artifacts is not None else store.run_dir(run_id)
        self.device = torch.device(device)
        # the env's arrays as tensors on the device (where its family has that form): the default off
        # the CPU; on the CPU only when asked (the tests), since numpy is the faster engine there
        self.env_on_device = self.device.type != "cpu" if env_on_device is None else env_on_device
        self.teacher = teacher
        self.on_progress = on_progress
        self.on_notice = on_notice or (lambda text: None)
        self.method_name = recipe.transfer.method if recipe.kind == "transfer" else "none"
        self.stop_requested = False
        # called before the net (and optimizer) are read for an evaluation, checkpoint or the final
        # scores: a population writes the member's slice of its stacked parameters back first
        self.before_net_use: Callable[[], None] | None = None

    # -------------------------------------------------------- build
    def _build(self) -> None:
        r = self.recipe
        torch.set_num_threads(r.train.threads)
        torch.manual_seed(r.seed)
        np.random.seed(r.seed)
        self.generator = torch.Generator().manual_seed(r.seed)
        self.env = make_env(r.env, r.seed, device=self.device if self.env_on_device else None)
        self.net = build_net(r, self.env.obs_shape, self.env.num_actions).to(self.device)
        options = r.transfer.options if r.kind == "transfer" else None
        self.method: Method = get(self.method_name)(options, self.teacher, r.train.steps, episode_limit(r.env))
        self.method.init_student(self.net)
        self.loss = PPOLoss(r.ppo, self.device)
        self.optimizer = make_optimizer(self.net, r.ppo)
        keep = max(r.train.score_states, r.energy.in_frames if r.energy.regularize else 0)
        self.ring = StateRing(keep, self.env.obs_shape, self.env.obs_dtype) if r.kind == "teacher" else None
        self.ood = None  # the teacher's fixed OOD set: (states, familiar labels)
        self.terms = [self.method]  # loss terms of every update, in order
        if r.kind == "teacher" and r.energy.regularize:
            self.ood = ood_set(r)
            self.terms.append(EnergyRegularization(r.energy, self.net, self.ring, torch.as_tensor(self.ood[0], device=self.device),
                                                   self.generator, self.device))
        self.step = 0
        self.updates = 0
        self.next_eval = 0
        self.next_ckpt = r.train.checkpoint_every
        self.last_ckpt_step = None
        obs, info = self.env.reset(seed=r.seed)
        self.cursor = EnvCursor(obs, info)

    # -------------------------------------------------------- checkpoints
    def _checkpoint(self) -> None:
        if self.last_ckpt_step == self.step:
            return
        self.last_ckpt_step = self.step
        self._net_in_use()
        path = self.dir / f"ckpt-{self.step}.pt"
        try:
            sha = self._save_checkpoint(path)
        except checkpoints.CheckpointError as exc:
            raise checkpoints.CheckpointError(f"{exc}; fix that, then `ebtl resume {self.run_id}` continues the run "
                                              f"from its last checkpoint") from None
        self.store.add_checkpoint(self.run_id, self.step, str(path.resolve()), sha)

    def _save_checkpoint(self, path: Path) -> str:
        return checkpoints.save(path, {
            "step": self.step, "updates": self.updates, "next_eval": self.next_eval, "next_ckpt": self.next_ckpt,
            "net": self.net.state_dict(), "optimizer": self.optimizer.state_dict(),
            "obs_shape": list(self.env.obs_shape), "num_actions": int(self.env.num_actions),
            "generator": self.generator.get_state(), "torch_rng": torch.get_rng_state(),
            "env": self.env.state_dict(), "cursor": self.cursor.state(),
            "method": self.method.state_dict(),
            # the teacher's recent training states, oldest first: resume refills the ring from them, and
            # a transfer from this checkpoint scores the last train.score_states of them for tau
            "states": self.ring.recent(len(self.ring.data)) if self.ring is not None else None,
        })

    def _latest_intact_checkpoint(self) -> dict | None:
        """The newest checkpoint that exists, matches its sha256 and loads; older ones are tried in
        turn when the newest is damaged (said in one line each)."""
        rows = self.store.checkpoints(self.run_id)
        for row in rows.sort_values("step", ascending=False).to_dict("records"):
            try:
                return checkpoints.load(self.store, row, self.device, f"checkpoint of run {self.run_id}")
            except checkpoints.CheckpointError as exc:
                self.on_notice(f"{exc}; trying the checkpoint before it")
        return None

    def _restore(self) -> None:
        state = self._latest_intact_checkpoint()
        if state is None:
            if not self.store.checkpoints(self.run_id).empty:
                self.on_notice(f"run {self.run_id}: no intact checkpoint; starting it again from step 0")
            self.store.truncate_after(self.run_id, -1)
            return
        self.net.load_state_dict(state["net"])
        restore_optimizer(self.optimizer, state["optimizer"])
        self.generator.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        self.env.load_state_dict(state["env"])
        self.cursor = EnvCursor.from_state(state["cursor"], self.device if self.cursor.on_device else None)
        self.method.load_state_dict(state["method"])
        if self.ring is not None and state["states"] is not None:
            self.ring.add(state["states"])
        self.step, self.updates = int(state["step"]), int(state["updates"])
        self.last_ckpt_step = self.step
        self.next_eval, self.next_ckpt = int(state["next_eval"]), int(state["next_ckpt"])
        self.store.truncate_after(self.run_id, self.step)

    # -------------------------------------------------------- pieces of the loop
    def _net_in_use(self) -> None:
        if self.before_net_use is not None:
            self.before_net_use()

    def _evaluate(self) -> dict:
        r = self.recipe
        self._net_in_use()
        result = evaluate(self.net, r.env, r.train.eval_episodes, r.seed + EVAL_SEED_OFFSET, self.device, self.step, actions=r.train.eval_actions)
        self.store.add_evaluation(self.run_id, self.step, episodes=result["episodes"], mean_return=result["mean_return"],
                                  std_return=result["std_return"], success_rate=result["success_rate"], extra=result["extra"] or None)
        self.method.on_evaluation(self.step, result["mean_return"])
        guide = self.method.eval_guidance(self.step)
        if guide is not None:  # the combined policy (JSRL's curriculum is judged on it), own seed
            combined = evaluate(self.net, r.env, r.train.eval_episodes, r.seed + EVAL_SEED_OFFSET + 1, self.device,
                                self.step, self.teacher.net, guide, actions=r.train.eval_actions)
            self.store.add_metrics(self.run_id, self.step, {"combined_eval_return": combined["mean_return"]})
            self.method.on_guided_evaluation(self.step, combined["mean_return"])
        return result

    def _write(self, batch, update_metrics: dict) -> None:
        if batch.records:
            self.store.add_steps(self.run_id, batch.records, self.recipe.train.record_flush, self.method.step_fields)
        if batch.episodes:
            cols = {k: np.array([e.get(k, np.nan) for e in batch.episodes]) for k in ("global_step", "env_index")}
            cols["ret"] = np.array([e["return"] for e in batch.episodes])
            cols["length"] = np.array([e["length"] for e in batch.episodes])
            if "success" in batch.episodes[0]:
                cols["success"] = np.array([e["success"] for e in batch.episodes])
            extra_keys = [k for k in batch.episodes[0] if k not in ("global_step", "env_index", "return", "length", "success")]
            if extra_keys:
                cols["extra"] = [{k: e[k] for k in extra_keys} for e in batch.episodes]
            self.store.add_episodes(self.run_id, cols)
        self.store.add_metrics(self.run_id, self.step, update_metrics)

    def _phi(self, states: np.ndarray) -> np.ndarray:
        return score_states(self.net, states, self.recipe.energy.temperature, self.device)

    def _finish_teacher(self) -> None:
        """Score, with the final network, the teacher's own recent training states (tau for any q
        later) and its fixed OOD set of target states with their familiar labels (what analysis
        reads: the energy figures and the sensitivity tests never rebuild a network), and the policy
        head's tanh saturation over those states (the metric ``policy_head_saturation``; NaN for a
        head without tanh) for the teachers table."""
        self._net_in_use()
        recent = self.ring.recent(self.recipe.train.score_states)
        self.store.add_energy_scores(self.run_id, self._phi(recent))
        saturation = tanh_saturation(self.net, torch.as_tensor(recent, device=self.device)) if len(recent) else float("nan")
        self.store.add_metrics(self.run_id, self.step, {HEAD_SATURATION: saturation})
        states, familiar = self.ood if self.ood is not None else ood_set(self.recipe)
        self.store.add_ood_scores(self.run_id, self._phi(states), familiar)

    # -------------------------------------------------------- main loop
    def request_stop(self) -> None:
        self.stop_requested = True

    def run(self, resume: bool = False) -> dict:
        self.stop_requested = False
        with stop_signals(self):
            return self._run(resume)

    def mark_stopped(self, status: str, error: str) -> None:
        """Record why the run stopped; if the database itself is what failed, leave the run to stale
        detection rather than hide the original error behind this one (the caller re-raises it)."""
        self.store.try_set_status(self.run_id, status, error=error)

    def _run(self, resume: bool) -> dict:
        self.start(resume)
        return self.loop()

    def start(self, resume: bool) -> None:
        """Build (and with ``resume`` restore) the run and mark it running; a failure here marks it."""
        r = self.recipe
        try:
            self._build()
            if resume:
                self._restore()
            if self.method.run_fields():
                self.store.update_run(self.run_id, **self.method.run_fields())
            # each stretch of training records what it computes on: bit identity holds within a platform
            self.store.add_segment(self.run_id, self.step, numeric_platform(str(self.device)), git_revision(), git_dirty())
            self.store.set_status(self.run_id, "running")
        except KeyboardInterrupt:
            self.mark_stopped("interrupted", f"run {self.run_id} {interrupted_reason()} before it started")
            raise
        except Exception as exc:
            self.mark_stopped("failed", f"{type(exc).__name__}: {exc}")
            raise
        self.horizon = r.ppo.batch_size // r.env.num_envs
        self.recent: list[float] = []
        self.last_eval = None
        self.t0, self.s0 = time.perf_counter(), self.step

    def loop(self) -> dict:
        """Train a started run to its budget (or to a stop request), then close it."""
        r = self.recipe
        try:
            self.first_evaluation()
            while self.step < r.train.budget:  # the schedules keep train.steps: a stop_at run is a prefix
                batch = self.collector().run(self.net)
                flat = self.update_batch(batch)
                stats = ppo_update(self.loss, self.optimizer, self.net, flat, r.ppo, self.generator, self.terms, self.step)
                self.after_update(batch, stats)
                if self.stop_requested:
                    self._checkpoint()
                    raise KeyboardInterrupt
            self.finish()
        except KeyboardInterrupt:
            self.mark_interrupted()
            raise
        except Exception as exc:
            self.mark_stopped("failed", f"{type(exc).__name__}: {exc}")
            raise
        finally:
            self.env.close()
        return self.summary()

    # the steps of ``loop``, which ``ebtl_core.population`` drives for each member in lockstep
    def first_evaluation(self) -> None:
        if self.step == 0 and self.next_eval == 0:
            self.last_eval = self._evaluate()
            self.next_eval = self.recipe.train.eval_every

    def collector(self) -> Collector:
        """The next rollout's per-run side (its network forward is the caller's)."""
        r = self.recipe
        self.env.set_global_step(self.step)
        return Collector(self.env, self.cursor, self.method, self.teacher, self.horizon, self.step, r.train.steps,
                         self.generator, self.device, r.train.record_steps,
                         r.energy if r.kind == "teacher" else None)  # phi of its own states: teachers only

    def update_batch(self, batch) -> dict[str, torch.Tensor]:
        """The flat update batch of a rollout: GAE targets and the value-loss weights added."""
        r = self.recipe
        tns = batch.tensors
        if self.ring is not None:
            self.ring.add(tns["observation"].flatten(0, 1).cpu().numpy())
        adv, target = gae(r.ppo, tns["state_value"], tns["next_value"], tns["reward"], tns["done"], tns["terminated"])
        weight = (tns["student_log_prob"] - tns["action_log_prob"]).exp().clamp(max=r.ppo.value_ratio_max)
        flat = {k: v.flatten(0, 1) for k, v in tns.items()}
        flat.update(advantage=adv.flatten(), value_target=target.flatten(), value_weight=weight.flatten())
        return flat

    def after_update(self, batch, stats) -> None:
        """Advance the counters, write the rollout's rows, evaluate and checkpoint on schedule."""
        r = self.recipe
        self.step += r.ppo.batch_size
        self.updates += 1
        self.recent.extend(e["return"] for e in batch.episodes)
        self.recent = self.recent[-100:]
        metrics = stats.as_dict()
        metrics["guided_fraction"] = float(batch.tensors["guided"].float().mean())
        metrics.update(self.method.metrics(self.step))
        self._write(batch, metrics)
        if self.step >= self.next_eval or self.step >= r.train.budget:
            self.last_eval = self._evaluate()
            self.next_eval = self.step - self.step % r.train.eval_every + r.train.eval_every
        if self.step >= self.next_ckpt and self.step < r.train.budget:
            # advance the schedule first: the checkpoint must hold the state after this step
            self.next_ckpt = self.step - self.step % r.train.checkpoint_every + r.train.checkpoint_every
            self._checkpoint()
        self.store.heartbeat(self.run_id, self.step)
        if self.on_progress is not None:
            rate = (self.step - self.s0) / max(time.perf_counter() - self.t0, 1e-9)
            self.on_progress(Progress(self.step, r.train.budget, rate,
                                      float(np.mean(self.recent)) if self.recent else None, self.last_eval))

    def finish(self) -> None:
        self._checkpoint()
        self.store.compact_steps(self.run_id, self.recipe.train.record_flush)
        if self.recipe.kind == "teacher":
            self._finish_teacher()
        self.store.set_status(self.run_id, "finished")

    def mark_interrupted(self) -> None:
        self.mark_stopped("interrupted", f"run {self.run_id} {interrupted_reason()}; resume with `ebtl resume {self.run_id}`")

    def summary(self) -> dict:
        elapsed = time.perf_counter() - self.t0
        return {"run_id": self.run_id, "steps": self.step, "seconds": elapsed,
                "steps_per_s": (self.step - self.s0) / max(elapsed, 1e-9), "last_eval": self.last_eval}
