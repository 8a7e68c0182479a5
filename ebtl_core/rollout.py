"""Collects one batch from the batched env with the acting method.

Both policies are sampled on the valid actions; where the method lets the teacher act, its action
and ITS log-prob are stored (the off-policy correction, see ppo.py). Per-step record fields are
returned alongside, so the runner can write them to the store without recomputing anything.

The env may be numpy (its outputs arrays) or on a device (``envs.make_env(..., device=...)``: its
outputs torch tensors there); on a device the rollout never leaves it but to learn which copies
finished, and the per-step records are copied to the host once per rollout, a column at a time."""
from __future__ import annotations

import contextlib

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch

from ebtl_core.energy import energy_score
from ebtl_core.methods.base import Method, StepContext, Teacher
from ebtl_core.nets import ActorCritic, masked_log_probs


# Below this many env copies PyTorch's native convolution beats oneDNN's on our tiny grids (measured
# on one CPU thread: 8 copies of a 9x9 grid, forward 0.47 ms native vs 0.84 ms oneDNN; at 16 copies
# oneDNN wins), so small-batch rollouts switch oneDNN off. The update's minibatches keep it.
ONEDNN_MIN_BATCH = 16
#: the per-step record columns a Collector gathers itself (a method's own step_fields come on top)
STANDARD_RECORDS = ("episode_step", "familiar", "phi", "tau", "delta", "in_distribution", "agent_cell", "agent_dir")


@contextlib.contextmanager
def onednn(enabled: bool):
    """Switch oneDNN convolutions on or off for a block (only that flag; torch's own `flags()`
    context also resets TF32 and precision settings)."""
    before = torch.backends.mkldnn.enabled
    torch.backends.mkldnn.enabled = enabled
    try:
        yield
    finally:
        torch.backends.mkldnn.enabled = before


def _host(x) -> np.ndarray:
    """An env output as a numpy array (a device tensor copied to the host)."""
    return x.cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def sample(logp: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """One action per row from log-probs, drawn with the run's CPU generator (same draws on any device)."""
    return torch.multinomial(logp.exp().cpu(), 1, generator=generator).squeeze(-1).to(logp.device)


@dataclass
class EnvCursor:
    """The live state between rollouts: current observation/info of every copy (numpy arrays, or
    tensors on the device of an on-device env)."""

    obs: np.ndarray
    info: dict

    @property
    def on_device(self) -> bool:
        """Whether the env's outputs are device tensors (an on-device env) rather than numpy arrays."""
        return isinstance(self.obs, torch.Tensor)

    def state(self) -> dict:
        """What a checkpoint stores: the same numpy arrays whichever form the env has."""
        return {"obs": _tree(self.obs, _host), "info": _tree(self.info, _host)}

    @classmethod
    def from_state(cls, state: dict, device: torch.device | None = None) -> "EnvCursor":
        """A cursor from ``state()``; with ``device``, its arrays as tensors there (an on-device env)."""
        if device is None:
            return cls(state["obs"], state["info"])
        on = lambda a: torch.as_tensor(a, device=device)  # noqa: E731
        return cls(_tree(state["obs"], on), _tree(state["info"], on))


def _tree(x, leaf: Callable):
    """``leaf`` applied to every array or tensor in nested dicts (other values as they are)."""
    if isinstance(x, dict):
        return {k: _tree(v, leaf) for k, v in x.items()}
    return leaf(x) if isinstance(x, (np.ndarray, torch.Tensor)) else x


@dataclass
class Batch:
    tensors: dict[str, torch.Tensor]                 # [T, N, ...]
    records: dict[str, np.ndarray]                   # [T * N] columns for the steps table
    episodes: list[dict] = field(default_factory=list)


class Collector:
    """One run's side of a rollout: everything of a step but the student's forward pass (sampling,
    the teacher's use, the method's decision, ``env.step``, the buffers and records). ``collect``
    drives one Collector with its own network; ``ebtl_core.population`` drives one per member with
    a single batched forward, so both share this bookkeeping and its random draws.

    Per step: ``obs()`` gives the observation to score, ``step(logits, value, t_logits, value_of)``
    takes the student's outputs on it (and the teacher's logits when ``run_teacher``; ``value_of``
    scores final observations for the time-limit bootstrap), then ``finish(last_value)`` with
    V(cursor's observation) returns the Batch."""

    def __init__(self, env, cursor: EnvCursor, method: Method, teacher: Teacher | None, horizon: int,
                 global_step: int, total_steps: int, generator: torch.Generator, device: torch.device,
                 record: bool, energy_cfg=None):
        self.env, self.cursor, self.method, self.teacher = env, cursor, method, teacher
        self.horizon, self.total_steps, self.generator, self.device = horizon, total_steps, generator, device
        self.record, self.energy_cfg = record, energy_cfg
        self.global_step = self.step_count = global_step
        self.n = env.num_envs
        self.bufs: dict[str, list] = {k: [] for k in ("obs", "mask", "act", "logp", "slogp", "val", "nval", "rew", "term",
                                                      "done", "guided", "tlogp")}
        # per-step record columns the rollout buffers above do not already hold
        self.rec: dict[str, list] = {k: [] for k in STANDARD_RECORDS}
        self.extra_fields = tuple(method.step_fields)  # a method's own per-step record fields
        for k in self.extra_fields:
            self.rec[k] = []
        self.episodes: list[dict] = []
        self.run_teacher = teacher is not None and (record or method.teacher_in_use(global_step))
        self.own_phi = teacher is None and energy_cfg is not None and record  # a teacher's own phi is only recorded
        self.on_device = cursor.on_device
        self._obs_t = self._mask_t = None
        self._own_logits: list[torch.Tensor] = []

    def obs(self) -> torch.Tensor:
        """The current observation of every copy, as a tensor on the device (cached for ``step``)."""
        self._obs_t = torch.as_tensor(self.cursor.obs, device=self.device)
        return self._obs_t

    def step(self, logits: torch.Tensor, value: torch.Tensor, t_logits: torch.Tensor | None,
             value_of: Callable[[torch.Tensor], torch.Tensor]) -> None:
        cursor, method, teacher, generator, device, n = self.cursor, self.method, self.teacher, self.generator, self.device, self.n
        b, rec, step = self.bufs, self.rec, self.step_count
        obs_t = self._obs_t
        mask = cursor.info["action_mask"]
        # a copy of a numpy mask: envs may share a read-only one (a device env's is fresh each step)
        mask_t = mask.to(device) if self.on_device else torch.tensor(mask, device=device)
        s_logp = masked_log_probs(logits, mask_t)
        action = sample(s_logp, generator)
        guided, phi = None, None
        fields: dict = {}
        if self.own_phi:  # a teacher's own run: its own familiarity, scored once per rollout in finish
            self._own_logits.append(logits)
        if self.run_teacher:
            t_logp = masked_log_probs(t_logits, mask_t)
            phi = energy_score(t_logits, teacher.temperature)
            ep_step = torch.as_tensor(cursor.info["episode_step"])
            guided, fields = method.teacher_acts(StepContext(step, self.total_steps, ep_step, phi, generator))
            guided = guided.to(device)  # methods decide on the CPU generator
            if guided.any():
                action = torch.where(guided, sample(t_logp, generator), action)
            b["tlogp"].append(t_logp)
        elif teacher is not None:  # teacher out of use: the method still draws what it always draws
            ep_step = torch.as_tensor(cursor.info["episode_step"])
            guided, _ = method.teacher_acts(StepContext(step, self.total_steps, ep_step, None, generator))
            if guided.any():
                raise RuntimeError(f"method {method.name!r} said the teacher is out of use from step {self.global_step} "
                                   f"(teacher_in_use) but let it act at step {step}")
            guided = guided.to(device)
        behaviour = s_logp.gather(-1, action[:, None]).squeeze(-1)
        student_logp = behaviour
        if guided is not None and guided.any():
            behaviour = torch.where(guided, t_logp.gather(-1, action[:, None]).squeeze(-1), student_logp)
        familiar = cursor.info["familiar"]
        episode_step = cursor.info["episode_step"]
        # the state's cell and facing (optional info keys: None where an env, or a cursor restored from
        # a checkpoint written before they existed, does not give them)
        agent_cell, agent_dir = cursor.info.get("agent_cell"), cursor.info.get("agent_dir")
        next_obs, reward, terminated, truncated, info = self.env.step(action if self.on_device else action.cpu().numpy())
        done = terminated | truncated
        cut = truncated & ~terminated
        if self.on_device:
            next_value = torch.zeros(n, dtype=torch.float32, device=device)
            if cut.any():  # bootstrap time limits from the final observation
                next_value[cut] = value_of(info["final_obs"][cut])
        else:
            next_value = np.zeros(n, dtype=np.float32)
            if cut.any():
                next_value[cut] = value_of(torch.as_tensor(info["final_obs"][cut], device=device)).cpu().numpy()
        b["obs"].append(obs_t); b["mask"].append(mask_t); b["act"].append(action); b["logp"].append(behaviour)
        b["slogp"].append(student_logp); b["val"].append(value); b["nval"].append(torch.as_tensor(next_value))
        b["rew"].append(torch.as_tensor(reward)); b["term"].append(torch.as_tensor(terminated))
        b["done"].append(torch.as_tensor(done)); b["guided"].append(guided if guided is not None else torch.zeros(n, dtype=torch.bool))
        if self.record:  # only appends here: the columns are built once per rollout, in finish
            rec["episode_step"].append(episode_step); rec["familiar"].append(familiar)
            rec["agent_cell"].append(agent_cell); rec["agent_dir"].append(agent_dir)
            if phi is not None:
                rec["phi"].append(phi)
            if "tau" in fields:
                rec["tau"].append(fields["tau"]); rec["delta"].append(fields["delta"])
                rec["in_distribution"].append(fields["in_distribution"])
            for k in self.extra_fields:
                if k in fields:
                    rec[k].append(fields[k])
        if done.any():
            ep = {k: _host(v) for k, v in info["episode"].items()}
            for i in np.flatnonzero(_host(done)):
                self.episodes.append({"global_step": step, "env_index": int(i),
                                      **{k: float(v[i]) for k, v in ep.items()}})
        cursor.obs, cursor.info = next_obs, info
        self.step_count = step + n

    def run(self, student: ActorCritic) -> Batch:
        """The whole rollout with ``student``'s own forward passes (``collect``)."""
        def value_of(obs: torch.Tensor) -> torch.Tensor:
            return student(obs)[1]

        with torch.no_grad(), onednn(self.n >= ONEDNN_MIN_BATCH):
            for _ in range(self.horizon):
                obs_t = self.obs()
                logits, value = student(obs_t)
                self.step(logits, value, self.teacher.net.logits(obs_t) if self.run_teacher else None, value_of)
            # V(s_T) bootstraps the last step of every copy that is still running
            _, last_value = student(torch.as_tensor(self.cursor.obs, device=self.device))
        return self.finish(last_value)

    def finish(self, last_value: torch.Tensor) -> Batch:
        """The Batch, given V(s_T) of the cursor's observation (it bootstraps every copy still running)."""
        b, device, n = self.bufs, self.device, self.n
        next_vals = torch.stack(b["nval"]).to(device)
        values = torch.stack(b["val"])
        dones = torch.stack(b["done"]).to(device)
        # V(s_{t+1}) is the next step's stored value unless the episode ended at t
        shifted = torch.cat([values[1:], last_value[None]], 0)
        next_vals = torch.where(dones, next_vals, shifted)
        tensors = {
            "observation": torch.stack(b["obs"]), "action_mask": torch.stack(b["mask"]), "action": torch.stack(b["act"]),
            "action_log_prob": torch.stack(b["logp"]), "student_log_prob": torch.stack(b["slogp"]),
            "state_value": values, "next_value": next_vals, "reward": torch.stack(b["rew"]).to(device),
            "terminated": torch.stack(b["term"]).to(device), "done": dones, "guided": torch.stack(b["guided"]).to(device),
        }
        if b["tlogp"]:
            tensors["teacher_logp"] = torch.stack(b["tlogp"])
        if self._own_logits:  # one batched score of the whole rollout, not one per step
            self.rec["phi"] = [energy_score(torch.stack(self._own_logits), self.energy_cfg.temperature)]
        records = step_records(self.rec, tensors, self.global_step, n, self.teacher is not None) if self.record else {}
        return Batch(tensors, records, self.episodes)


def collect(env, cursor: EnvCursor, student: ActorCritic, method: Method, teacher: Teacher | None,
            horizon: int, global_step: int, total_steps: int, generator: torch.Generator,
            device: torch.device, record: bool, energy_cfg=None) -> Batch:
    """Step ``horizon`` times. ``phi`` is the teacher's energy score, or, in a teacher's own run
    (no teacher), the training network's score of its own states, with ``energy_cfg``'s settings.

    The teacher's forward pass is skipped for the whole rollout when nothing can use it: no step is
    recorded (so no phi is stored) and the method says the teacher is out of use from
    ``global_step`` on (``Method.teacher_in_use``: it can no longer act and the update reads no
    teacher log-probs). ``teacher_acts`` is still called, with ``phi=None``, so the method draws the
    same random numbers as when the teacher runs: skipping changes no number."""
    return Collector(env, cursor, method, teacher, horizon, global_step, total_steps, generator, device, record,
                     energy_cfg).run(student)


def step_records(rec: dict[str, list], tensors: dict[str, torch.Tensor], first_step: int, n: int,
                 has_teacher: bool) -> dict[str, np.ndarray]:
    """The per-step rows of one rollout, time-major (step t, copy i at row t * n + i). Columns a run
    does not produce (phi without a teacher or energy, tau/delta/in_distribution without a gate,
    guided/correct without a teacher, cell_x/cell_y/facing from an env without ``info["agent_cell"]``)
    stay out: NULL in the store."""
    rec = {k: _columns_on_host(parts) for k, parts in rec.items()}
    horizon = len(rec["familiar"])
    familiar = np.concatenate(rec["familiar"]).astype(bool)
    out = {
        "global_step": np.repeat(first_step + n * np.arange(horizon, dtype=np.int64), n),
        "env_index": np.tile(np.arange(n, dtype=np.int64), horizon),
        "episode_step": np.concatenate(rec["episode_step"]),
        "familiar": familiar,
        "action": tensors["action"].reshape(-1).cpu().numpy(),
        "reward": tensors["reward"].reshape(-1).cpu().numpy(),
        "done": tensors["done"].reshape(-1).cpu().numpy(),
    }
    if has_teacher:
        guided = tensors["guided"].reshape(-1).cpu().numpy()
        out["guided"], out["correct"] = guided, guided & familiar
    if rec["phi"]:
        out["phi"] = np.concatenate(rec["phi"]).reshape(-1)  # per-step [n] parts, or one [horizon, n]
    if rec["tau"]:
        out["tau"] = np.repeat(np.asarray(rec["tau"], dtype=np.float64), n)
        out["delta"] = np.repeat(np.asarray(rec["delta"], dtype=np.float64), n)
        out["in_distribution"] = np.concatenate(rec["in_distribution"])
    for k, parts in rec.items():  # a method's own fields (Method.step_fields): a value per copy per step
        if k not in STANDARD_RECORDS and parts:
            if len(parts) != horizon:
                raise RuntimeError(f"the method's step field {k!r} came on {len(parts)} of {horizon} steps of a "
                                   f"recorded rollout: teacher_acts must return its step_fields on every step")
            out[k] = np.concatenate([np.broadcast_to(np.asarray(p), (n,)) for p in parts])
    cells = rec.get("agent_cell", [])
    if any(c is not None for c in cells):
        xy = _int_rows(cells, n, 2)
        out["cell_x"], out["cell_y"] = xy[:, 0], xy[:, 1]
    dirs = rec.get("agent_dir", [])
    if any(d is not None for d in dirs):
        out["facing"] = _int_rows(dirs, n, None)
    return out


def _columns_on_host(parts: list) -> list:
    """One record column's per-step parts on the host: device tensors stacked and copied in one go."""
    if parts and all(isinstance(p, torch.Tensor) for p in parts):
        return list(torch.stack(parts).cpu().numpy())
    return parts


def _int_rows(parts: list, n: int, width: int | None) -> np.ndarray:
    """Stack per-step int arrays ([n] or [n, width]) into rows; a step without them (None) becomes
    None rows (an object array, NULL in the store)."""
    shape = (n,) if width is None else (n, width)
    if all(p is not None for p in parts):
        return np.concatenate([np.asarray(p, dtype=np.int64).reshape(shape) for p in parts])
    rows = [np.asarray(p, dtype=np.int64).reshape(shape).astype(object) if p is not None else np.full(shape, None, object)
            for p in parts]
    return np.concatenate(rows)
