"""Turns a validated recipe into a run: build env, nets, method and PPO; train; evaluate;
checkpoint; record everything in the store; resume after a crash or Ctrl-C.

Consistency under interruption: step/episode/metric rows are written at update boundaries, a
checkpoint is written to a temporary file and renamed before its row is added, and a resumed run
first deletes every row after its checkpoint's step, so no row is ever duplicated or orphaned.
"""
from __future__ import annotations

import hashlib
import io
import os
import pickle
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ebtl_core.energy import energy_regularization_loss, energy_score
from ebtl_core.envs import episode_limit, make_env
from ebtl_core.methods import METHODS, Method, Teacher
from ebtl_core.nets import ActorCritic, build_actor_critic, masked_log_probs
from ebtl_core.ppo import build_loss, gae, ppo_update
from ebtl_core.recipe import Recipe, env_label, ood_env_config, validate
from ebtl_core.rollout import EnvCursor, collect, sample


class RunError(RuntimeError):
    """A run that cannot start or continue for a reason the user can fix (one-line message)."""


EVAL_SEED_OFFSET = 1_000_003
OOD_SEED_OFFSET = 2_000_003


def git_revision() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def build_net(recipe: Recipe, obs_shape, num_actions) -> ActorCritic:
    m = recipe.model
    return build_actor_critic(m.arch, tuple(obs_shape), num_actions, m.hidden, tuple(m.trunk_hidden))


# ---------------------------------------------------------------- teachers

def stored_recipe(run: dict) -> Recipe:
    """The resolved recipe a run stored."""
    import yaml
    return validate(yaml.safe_load(run["recipe_text"]), f"recipe of run {run['id']}")


def load_teacher(store, ref, step: int | None, target_env, device: torch.device) -> Teacher:
    """A finished teacher run (id or name) as a frozen Teacher that fits ``target_env``."""
    run = store.get_run(ref)
    if run["kind"] != "teacher":
        raise RunError(f"run {run['id']} ({run['name']}) is a {run['kind']} run, not a teacher; see `ebtl list runs --kind teacher`")
    if run["status"] != "finished":
        raise RunError(f"teacher run {run['id']} ({run['name']}) is {run['status']}, not finished; resume it with `ebtl resume {run['id']}`")
    recipe = stored_recipe(run)
    ckpts = store.checkpoints(run["id"])
    if ckpts.empty:
        raise RunError(f"teacher run {run['id']} has no checkpoints")
    if step is None:
        row = ckpts.sort_values("step").iloc[-1]
    else:
        match = ckpts[ckpts["step"] == step]
        if match.empty:
            raise RunError(f"teacher run {run['id']} has no checkpoint at step {step}; it has {', '.join(map(str, ckpts['step']))}")
        row = match.iloc[0]
    path = Path(row["path"])
    if not path.is_file():
        raise RunError(f"teacher checkpoint {path} is missing (run {run['id']}, step {row['step']})")
    if sha256_file(path) != row["sha256"]:
        raise RunError(f"teacher checkpoint {path} does not match its recorded sha256; it was changed or damaged")
    state = torch.load(path, map_location=device, weights_only=False)
    probe = make_env(target_env, seed=0, num_envs=1)
    t_env = make_env(recipe.env, seed=0, num_envs=1)
    if tuple(probe.obs_shape) != tuple(t_env.obs_shape) or probe.num_actions != t_env.num_actions:
        raise RunError(f"teacher run {run['id']} was trained on observations {tuple(t_env.obs_shape)} with "
                       f"{t_env.num_actions} actions, but the target env has {tuple(probe.obs_shape)} and "
                       f"{probe.num_actions}; use a teacher trained with the same grid size/observation/layout")
    probe.close(); t_env.close()
    net = build_net(recipe, t_env.obs_shape, t_env.num_actions).to(device)
    net.load_state_dict(state["net"])
    final_step = int(ckpts["step"].max())
    if int(row["step"]) == final_step:
        scores = store.energy_scores(run["id"])
    else:  # an earlier checkpoint scores the training states it kept itself
        states = state["states"][-recipe.train.score_states:]
        with torch.no_grad():
            logits = net.logits(torch.as_tensor(states, device=device))
            scores = energy_score(logits, recipe.energy.temperature).cpu().numpy()
    if len(scores) == 0:
        raise RunError(f"teacher run {run['id']} has no stored energy scores; it must finish training to store them")
    return Teacher(net, np.asarray(scores), recipe.energy.temperature, recipe.energy.masked, run["id"], int(row["step"]))


# ---------------------------------------------------------------- evaluation and state sets

def evaluate(net: ActorCritic, env_config, episodes: int, seed: int, device: torch.device, global_step: int = 0) -> dict:
    """The policy acting alone (sampled actions) for exactly one episode in each of ``episodes`` copies.

    The env's clock is set to ``global_step``, so a decaying reward shaping (Overcooked) pays what
    training pays at that point; ``extra.sparse_return`` holds the undecayed task reward."""
    env = make_env(env_config, seed, num_envs=episodes)
    env.set_global_step(global_step)
    gen = torch.Generator().manual_seed(seed)
    obs, info = env.reset(seed=seed)
    finished = np.zeros(episodes, dtype=bool)
    results: dict[str, np.ndarray] = {}
    with torch.no_grad():
        while not finished.all():
            logits, _ = net(torch.as_tensor(obs, device=device))
            action = sample(masked_log_probs(logits, torch.tensor(info["action_mask"], device=device)), gen)
            obs, _, term, trunc, info = env.step(action.cpu().numpy())
            newly = (term | trunc) & ~finished
            for key, values in info["episode"].items():
                results.setdefault(key, np.zeros(episodes))[newly] = values[newly]
            finished |= newly
    env.close()
    out = {"episodes": episodes, "mean_return": float(results["return"].mean()), "std_return": float(results["return"].std())}
    out["success_rate"] = float(results["success"].mean()) if "success" in results else None
    out["extra"] = {k: float(v.mean()) for k, v in results.items() if k not in ("return", "success")}
    return out


def random_policy_states(env_config, episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Observations of ``episodes`` uniform-random-policy episodes (over valid actions), the teacher's
    OOD set, with each state's ground-truth familiar label."""
    env = make_env(env_config, seed)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    states, familiar, done_count = [], [], 0
    while done_count < episodes:
        states.append(obs.copy())
        familiar.append(np.asarray(info["familiar"], dtype=bool).copy())
        mask = info["action_mask"]
        scores = rng.random(mask.shape) * mask
        obs, _, term, trunc, info = env.step(scores.argmax(-1))
        done_count += int((term | trunc).sum())
    env.close()
    return np.concatenate(states), np.concatenate(familiar)


class StateRing:
    """The most recent ``capacity`` training observations (ID set of the energy loss, and score states)."""

    def __init__(self, capacity: int, obs_shape, dtype):
        self.data = np.zeros((capacity, *obs_shape), dtype=dtype)
        self.count = 0

    def add(self, obs: np.ndarray) -> None:
        cap = len(self.data)
        idx = (self.count + np.arange(len(obs))) % cap
        self.data[idx] = obs
        self.count += len(obs)

    def recent(self, k: int) -> np.ndarray:
        """The last min(k, filled) states, oldest first."""
        cap = len(self.data)
        k = min(k, self.count, cap)
        idx = (self.count - k + np.arange(k)) % cap
        return self.data[idx]


# ---------------------------------------------------------------- the run

@dataclass
class Progress:
    step: int
    total: int
    steps_per_s: float
    recent_return: float | None
    last_eval: dict | None = None
    extra: dict = field(default_factory=dict)


class Runner:
    def __init__(self, recipe: Recipe, store, run_id: int, artifacts: Path, device: str = "cpu",
                 teacher: Teacher | None = None, on_progress: Callable[[Progress], None] | None = None):
        self.recipe, self.store, self.run_id = recipe, store, run_id
        self.dir = Path(artifacts) / f"run-{run_id}"
        self.device = torch.device(device)
        self.teacher = teacher
        self.on_progress = on_progress
        self.method_name = recipe.transfer.method if recipe.kind == "transfer" else "none"

    # -------------------------------------------------------- build
    def _build(self) -> None:
        r = self.recipe
        torch.set_num_threads(r.train.threads)
        torch.manual_seed(r.seed)
        np.random.seed(r.seed)
        self.generator = torch.Generator().manual_seed(r.seed)
        self.env = make_env(r.env, r.seed)
        self.net = build_net(r, self.env.obs_shape, self.env.num_actions).to(self.device)
        method_cls = METHODS[self.method_name]
        self.method: Method = method_cls(r.transfer, self.teacher, r.train.steps, episode_limit(r.env))
        self.method.init_student(self.net)
        self.loss = build_loss(self.net, r.ppo)
        self.optimizer = torch.optim.Adam([p for p in self.net.parameters() if p.requires_grad], lr=r.ppo.lr)
        keep = max(r.train.score_states, r.energy.in_frames if r.energy.regularize else 0)
        self.ring = StateRing(keep, self.env.obs_shape, self.env.obs_dtype) if r.kind == "teacher" else None
        self.ood = None
        if r.kind == "teacher" and r.energy.regularize:
            states, _ = random_policy_states(ood_env_config(r), r.energy.ood_episodes, r.seed + OOD_SEED_OFFSET)
            self.ood = torch.as_tensor(states, device=self.device)
        self.step = 0
        self.updates = 0
        self.next_eval = 0
        self.next_ckpt = r.train.checkpoint_every
        obs, info = self.env.reset(seed=r.seed)
        self.cursor = EnvCursor(obs, info)

    # -------------------------------------------------------- checkpoints
    def _checkpoint(self) -> None:
        if getattr(self, "last_ckpt_step", None) == self.step:
            return
        self.last_ckpt_step = self.step
        self.dir.mkdir(parents=True, exist_ok=True)
        path = self.dir / f"ckpt-{self.step}.pt"
        state = {
            "step": self.step, "updates": self.updates, "next_eval": self.next_eval, "next_ckpt": self.next_ckpt,
            "net": self.net.state_dict(), "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(), "torch_rng": torch.get_rng_state(),
            "env": pickle.dumps(self.env), "cursor": pickle.dumps(self.cursor),
            "method": self.method.state_dict(),
            # the teacher's recent training states, oldest first: resume refills the ring from them, and
            # a transfer from this checkpoint scores the last train.score_states of them for tau
            "states": self.ring.recent(len(self.ring.data)) if self.ring is not None else None,
        }
        tmp = path.with_suffix(".tmp")
        buf = io.BytesIO()
        torch.save(state, buf)
        tmp.write_bytes(buf.getvalue())
        os.replace(tmp, path)
        self.store.add_checkpoint(self.run_id, self.step, str(path.resolve()), sha256_file(path))

    def _restore(self) -> None:
        ckpt = self.store.latest_checkpoint(self.run_id)
        if ckpt is None:
            self.store.truncate_after(self.run_id, -1)
            return
        path = Path(ckpt["path"])
        if not path.is_file():
            raise RunError(f"checkpoint {path} of run {self.run_id} is missing; cannot resume")
        state = torch.load(path, map_location=self.device, weights_only=False)
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        self.env = pickle.loads(state["env"])
        self.cursor = pickle.loads(state["cursor"])
        self.method.load_state_dict(state["method"])
        if self.ring is not None and state["states"] is not None:
            self.ring.add(state["states"])
        self.step, self.updates = state["step"], state["updates"]
        self.last_ckpt_step = self.step
        self.next_eval, self.next_ckpt = state["next_eval"], state["next_ckpt"]
        self.store.truncate_after(self.run_id, self.step)

    # -------------------------------------------------------- pieces of the loop
    def _evaluate(self) -> dict:
        r = self.recipe
        result = evaluate(self.net, r.env, r.train.eval_episodes, r.seed + EVAL_SEED_OFFSET, self.device, self.step)
        self.store.add_evaluation(self.run_id, self.step, episodes=result["episodes"], mean_return=result["mean_return"],
                                  std_return=result["std_return"], success_rate=result["success_rate"], extra=result["extra"] or None)
        self.method.on_evaluation(self.step, result["mean_return"])
        return result

    def _extra_loss(self):
        method, r = self.method, self.recipe
        energy_on = self.ood is not None
        if not (method.needs_student_logits() or energy_on):
            return None
        step = self.step
        ids = self.ring.recent(r.energy.in_frames) if energy_on else None  # the ID set for this update

        def extra(mb):
            total = None
            if method.needs_student_logits():
                total = method.extra_loss(self.net.logits(mb["observation"]), mb, step)
            if energy_on:
                e = r.energy
                pick_in = torch.randint(len(ids), (e.batch,), generator=self.generator)
                pick_out = torch.randint(len(self.ood), (e.batch,), generator=self.generator)
                phi_in = energy_score(self.net.logits(torch.as_tensor(ids[pick_in.numpy()], device=self.device)), e.temperature)
                phi_out = energy_score(self.net.logits(self.ood[pick_out]), e.temperature)
                reg = e.weight * energy_regularization_loss(phi_in, phi_out, e.m_in, e.m_out)
                total = reg if total is None else total + reg
            return total
        return extra

    def _write(self, batch, update_metrics: dict) -> None:
        if batch.records:
            self.store.add_steps(self.run_id, batch.records)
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

    def _finish_teacher(self) -> None:
        """Score the teacher's own recent training states with the final network (tau for any q later)."""
        states = self.ring.recent(self.recipe.train.score_states)
        with torch.no_grad():
            phi = energy_score(self.net.logits(torch.as_tensor(states, device=self.device)), self.recipe.energy.temperature)
        self.store.add_energy_scores(self.run_id, phi.cpu().numpy())

    # -------------------------------------------------------- main loop
    def _install_stop_handlers(self) -> dict:
        """First Ctrl-C (or SIGTERM, as batch schedulers send): stop at the next update boundary,
        checkpoint, mark the run interrupted. A second signal: stop at once."""
        self.stop_requested = False
        if threading.current_thread() is not threading.main_thread():
            return {}

        def handler(signum, frame):
            if self.stop_requested:
                raise KeyboardInterrupt
            self.stop_requested = True
        return {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}

    def run(self, resume: bool = False) -> dict:
        previous = self._install_stop_handlers()
        try:
            return self._run(resume)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def _run(self, resume: bool) -> dict:
        r = self.recipe
        self._build()
        if resume:
            self._restore()
        self.store.set_status(self.run_id, "running")
        horizon = r.ppo.batch_size // r.env.num_envs
        recent: list[float] = []
        last_eval = None
        t0, s0 = time.perf_counter(), self.step
        try:
            if self.step == 0 and self.next_eval == 0:
                last_eval = self._evaluate()
                self.next_eval = r.train.eval_every
            while self.step < r.train.steps:
                self.env.set_global_step(self.step)
                batch = collect(self.env, self.cursor, self.net, self.method, self.teacher, horizon, self.step,
                                r.train.steps, self.generator, self.device, r.train.record_steps,
                                r.energy if r.kind == "teacher" else None)  # phi of its own states: teachers only
                tns = batch.tensors
                if self.ring is not None:
                    self.ring.add(tns["observation"].flatten(0, 1).cpu().numpy())
                adv, target = gae(r.ppo, tns["state_value"], tns["next_value"], tns["reward"], tns["done"], tns["terminated"])
                weight = (tns["student_log_prob"] - tns["action_log_prob"]).exp().clamp(max=r.ppo.value_ratio_max)
                flat = {k: v.flatten(0, 1) for k, v in tns.items()}
                flat.update(advantage=adv.flatten(), value_target=target.flatten(), value_weight=weight.flatten())
                stats = ppo_update(self.loss, self.optimizer, self.net, flat, r.ppo, self.generator, self._extra_loss())
                self.step += r.ppo.batch_size
                self.updates += 1
                recent.extend(e["return"] for e in batch.episodes)
                recent = recent[-100:]
                metrics = stats.as_dict()
                metrics["guided_fraction"] = float(tns["guided"].float().mean())
                metrics.update(self.method.metrics(self.step))
                self._write(batch, metrics)
                if self.step >= self.next_eval or self.step >= r.train.steps:
                    last_eval = self._evaluate()
                    self.next_eval = self.step - self.step % r.train.eval_every + r.train.eval_every
                if self.step >= self.next_ckpt and self.step < r.train.steps:
                    # advance the schedule first: the checkpoint must hold the state after this step
                    self.next_ckpt = self.step - self.step % r.train.checkpoint_every + r.train.checkpoint_every
                    self._checkpoint()
                self.store.heartbeat(self.run_id, self.step)
                if self.on_progress is not None:
                    rate = (self.step - s0) / max(time.perf_counter() - t0, 1e-9)
                    self.on_progress(Progress(self.step, r.train.steps, rate,
                                              float(np.mean(recent)) if recent else None, last_eval))
                if self.stop_requested:
                    self._checkpoint()
                    raise KeyboardInterrupt
            self._checkpoint()
            if r.kind == "teacher":
                self._finish_teacher()
            self.store.set_status(self.run_id, "finished")
        except KeyboardInterrupt:
            self.store.set_status(self.run_id, "interrupted", error="interrupted by the user (Ctrl-C); resume with `ebtl resume`")
            raise
        except Exception as exc:
            self.store.set_status(self.run_id, "failed", error=f"{type(exc).__name__}: {exc}")
            raise
        finally:
            self.env.close()
        elapsed = time.perf_counter() - t0
        return {"run_id": self.run_id, "steps": self.step, "seconds": elapsed,
                "steps_per_s": (self.step - s0) / max(elapsed, 1e-9), "last_eval": last_eval}


def create_run(store, recipe: Recipe, *, name: str | None, recipe_path: str | None, command: str | None,
               teacher: Teacher | None = None, device: str = "cpu") -> int:
    method = recipe.transfer.method if recipe.kind == "transfer" else None
    base = name or recipe.name or Path(recipe_path or "run").stem
    if name is None:
        base = f"{base}-{method}-s{recipe.seed}" if method else f"{base}-s{recipe.seed}"
        base = store.unique_name(base)
    return store.create_run(kind=recipe.kind, name=base, env=env_label(recipe.env), seed=recipe.seed,
                            recipe_text=recipe.to_yaml(), recipe_hash=recipe.hash(), total_steps=recipe.train.steps,
                            method=method, teacher_run_id=teacher.run_id if teacher else None,
                            recipe_path=recipe_path, command=command, git_rev=git_revision(), device=device)
