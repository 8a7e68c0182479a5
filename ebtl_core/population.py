"""Populations: P runs of one recipe (seeds s, s+1, ..., s+P-1) trained in one process in lockstep,
their network work batched (``train.population``).

On CPU our networks are tiny (8 env copies per rollout forward, minibatches of 32-128), so per-op
overhead dominates; evaluating the P student networks in one ``torch.func.vmap`` call amortises it.
Everything else stays per run and goes through the single-run code: the members are ordinary
``Runner`` objects (own env, method, generator, store rows, evaluations, checkpoints), each rollout
step is the member's own ``rollout.Collector.step`` given its slice of the batched forward, and each
member's loss is ``PPOLoss.from_outputs`` + ``ppo.minibatch_loss`` on its slice, its minibatch
permutation drawn from its own generator.

The update: each member's forward runs on its own slice of the stacked parameters, one member after
another (``StackedNets.member_outputs``: on CPU the vmapped forward + backward, grouped convolutions,
is slower than P small dense ones), the members' losses are summed and back-propagated once (member
i's loss reads only member i's parameters, so each slice of the stacked gradient is that member's
own), the gradient is
clipped per member (``clip_grad_norm_``'s rule on that member's slice of every parameter), and one
foreach Adam steps the stacked parameters (Adam is elementwise: P independent Adams).

Before a member's evaluation, checkpoint or final scores (``Runner.before_net_use``) its slice is
written back into its own network and its own Adam state is rebuilt from the stacked one, so a
member's checkpoint is exactly a single run's: ``ebtl resume RUN`` continues one member alone.

Given the same batch, a member's update is bit for bit its single run's (tests/test_population.py).
A member's rows are still not bit for bit those of the same seed trained alone: the rollout's
vmapped forward is a grouped convolution that rounds differently (docs/architecture.md,
"Populations", measures it), and the actions sampled from it can then differ.
"""
from __future__ import annotations

import copy
import time
from typing import Callable

import numpy as np
import torch
from torch.func import functional_call, stack_module_state, vmap

from ebtl_core.energy import EnergyRegularization
from ebtl_core.ppo import average_stats, epoch_minibatches, minibatch_loss, restore_optimizer
from ebtl_core.rollout import ONEDNN_MIN_BATCH, onednn
from ebtl_core.runner import Progress, Runner, interrupted_reason, stop_signals


def clip_grad_norm_per_member(params: list[torch.Tensor], max_norm: float) -> torch.Tensor:
    """``torch.nn.utils.clip_grad_norm_`` (2-norm) applied to each member's slice [i] of every
    stacked parameter's gradient on its own: member i's norm is that of its slices only, and only
    its slices are scaled. Returns the [P] total norms before clipping."""
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return torch.zeros(0)
    members = grads[0].shape[0]
    norms = torch.stack([torch.linalg.vector_norm(g.reshape(members, -1), 2, dim=1) for g in grads], 1)
    total = torch.linalg.vector_norm(norms, 2, dim=1)
    coef = (max_norm / (total + 1e-6)).clamp(max=1.0)  # clip_grad_norm_'s rule, per member
    for g in grads:
        g.mul_(coef.reshape(members, *([1] * (g.dim() - 1))))
    return total


class StackedNets:
    """The P members' student networks as stacked parameters [P, ...] (and buffers), evaluated in one
    vmapped ``functional_call``, with one Adam over the stacked trainable parameters."""

    def __init__(self, members: list[Runner]):
        nets = [m.net for m in members]
        self.members = members
        self.size = len(nets)
        self.base = copy.deepcopy(nets[0])  # the module whose forward is called with the stacked state
        self.params, self.buffers = stack_module_state(nets)
        # make_optimizer's parameters, in its order: the trainable ones (fine-tuning freezes some)
        self.trainable = [k for k, p in nets[0].named_parameters() if p.requires_grad]
        cfg = members[0].recipe.ppo
        self.optimizer = torch.optim.Adam([self.params[k] for k in self.trainable], lr=cfg.lr, foreach=True)
        self._stack_optimizer_state()

        def forward(params, buffers, obs):
            return functional_call(self.base, (params, buffers), (obs,))
        self.forward = vmap(forward)

    def __call__(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """[P, B, ...] observations -> ([P, B, A] logits, [P, B] values)."""
        return self.forward(self.params, self.buffers, obs)

    def member_state(self, i: int) -> tuple[dict, dict]:
        return {k: v[i] for k, v in self.params.items()}, {k: v[i] for k, v in self.buffers.items()}

    def member_outputs(self, obs: list[torch.Tensor]) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """The update's forward: member i's (logits, value) on ``obs[i]`` through its own slice, one
        member after another (not vmapped). Each stacked parameter is unbound once, so the backward
        stacks the members' gradients into it in one op. On CPU this is faster than the vmapped
        forward + backward, whose grouped convolutions are slow in oneDNN (benchmarks/population.py
        --micro), and each member's forward and backward are its single run's kernels on its
        single run's shapes: a member's losses and gradients are bit for bit those of its net alone
        (tests/test_population.py)."""
        params = {k: v.unbind(0) for k, v in self.params.items()}
        buffers = {k: v.unbind(0) for k, v in self.buffers.items()}
        return [functional_call(self.base, ({k: v[i] for k, v in params.items()}, {k: v[i] for k, v in buffers.items()}), (o,))
                for i, o in enumerate(obs)]

    def member_forward(self, i: int, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Member i's own (unbatched) forward on its slice: the few final observations of a
        time-limit bootstrap, and the energy regularisation's sampled states (with grad)."""
        return functional_call(self.base, self.member_state(i), (obs,))

    # ---------------------------------------------------- optimizer state between stacked and members
    def _stack_optimizer_state(self) -> None:
        """The members' own Adam states (a resumed checkpoint's) stacked into the stacked Adam."""
        states = [m.optimizer.state_dict() for m in self.members]
        if not states[0]["state"]:
            return
        stacked = {}
        for j, first in states[0]["state"].items():
            stacked[j] = {k: torch.stack([s["state"][j][k] for s in states]) if v.dim() > 0 else v.clone()
                          for k, v in first.items()}
        restore_optimizer(self.optimizer, {"state": stacked, "param_groups": self.optimizer.state_dict()["param_groups"]})

    def write_back(self, i: int) -> None:
        """Member i's slice into its own network, and its own Adam state from the stacked one."""
        member = self.members[i]
        with torch.no_grad():
            for k, p in member.net.named_parameters():
                p.copy_(self.params[k][i])
            for k, b in member.net.named_buffers():
                b.copy_(self.buffers[k][i])
        sd = self.optimizer.state_dict()
        state = {j: {k: (v[i] if v.dim() > 0 else v).clone() for k, v in st.items()} for j, st in sd["state"].items()}
        restore_optimizer(member.optimizer, {"state": state, "param_groups": copy.deepcopy(sd["param_groups"])})


class _MemberLogits:
    """What ``EnergyRegularization`` calls as its ``net``: member i's logits through its slice of
    the stacked parameters, so its loss reaches the stacked gradient."""

    def __init__(self, stack: StackedNets, i: int):
        self.stack, self.i = stack, i

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        return self.stack.member_forward(self.i, obs)[0]


class Population:
    """Train ``members`` (Runners of one recipe but for the seed, none started) in lockstep."""

    def __init__(self, members: list[Runner], on_progress: Callable[[Progress], None] | None = None,
                 on_notice: Callable[[str], None] | None = None):
        if not members:
            raise ValueError("a population needs at least one member")
        self.members = members
        self.on_progress = on_progress
        self.on_notice = on_notice or (lambda text: None)
        self.stop_requested = False
        self.done: set[int] = set()   # indices of members that finished

    # ---------------------------------------------------- signals, as Runner.run
    def request_stop(self) -> None:
        self.stop_requested = True
        for m in self.members:  # the one-by-one path checks the members' own flags
            m.request_stop()

    def run(self, resume: bool = False) -> list[dict]:
        with stop_signals(self):
            return self._run(resume)

    def _mark_unfinished(self, interrupted: bool, error: str) -> None:
        for i, m in enumerate(self.members):
            if i in self.done:
                continue
            if interrupted:
                m.mark_interrupted()
            else:
                m.mark_stopped("failed", error)

    def _run(self, resume: bool) -> list[dict]:
        started: list[Runner] = []
        rng_states: list[torch.Tensor] = []
        try:
            for m in self.members:
                m.start(resume)  # marks itself failed / interrupted if it cannot start
                started.append(m)
                # what nothing in training draws from, per member as a single run has it (net init)
                rng_states.append(torch.get_rng_state())
        except BaseException as exc:
            # the member that could not start marked itself; the others say why they did not go on
            interrupted = isinstance(exc, KeyboardInterrupt)
            failing = self.members[len(started)]
            for m in started:
                m.env.close()
            for m in self.members:
                if m is failing:
                    continue
                if interrupted:
                    m.mark_stopped("interrupted", f"run {m.run_id} {interrupted_reason()} before it started")
                else:
                    m.mark_stopped("failed", f"run {failing.run_id} of its population could not start: {type(exc).__name__}: {exc}")
            raise
        steps = {m.step for m in self.members}
        if len(steps) > 1:
            ids = ", ".join(f"{m.run_id} at step {m.step:,}" for m in self.members)
            self.on_notice(f"the population's runs restored to different steps ({ids}); training them one by one")
            return [m.loop() for m in self.members]
        return self._lockstep(rng_states)

    # ---------------------------------------------------- the lockstep loop
    def _lockstep(self, rng_states: list[torch.Tensor]) -> list[dict]:
        members = self.members
        first = members[0]
        total = first.recipe.train.budget  # a stop_at run ends early; its schedules keep train.steps
        t0, s0 = time.perf_counter(), sum(m.step for m in members)
        try:
            stack = StackedNets(members)
            for i, m in enumerate(members):
                def sync(i=i):
                    stack.write_back(i)
                    torch.set_rng_state(rng_states[i])
                m.before_net_use = sync
                for term in m.terms:
                    if isinstance(term, EnergyRegularization):
                        term.net = _MemberLogits(stack, i)
            for m in members:
                m.first_evaluation()
            while first.step < total:
                batches = self._collect(stack, [m.collector() for m in members])
                flats = [m.update_batch(b) for m, b in zip(members, batches)]
                stats = self._update(stack, flats)
                for m, batch, st in zip(members, batches, stats):
                    m.after_update(batch, st)
                self._progress(t0, s0)
                if self.stop_requested:
                    for m in members:
                        m._checkpoint()
                    raise KeyboardInterrupt
            for i, m in enumerate(members):
                m.finish()
                self.done.add(i)
        except KeyboardInterrupt:
            self._mark_unfinished(True, "")
            raise
        except Exception as exc:
            self._mark_unfinished(False, f"{type(exc).__name__}: {exc}")
            raise
        finally:
            for m in members:
                m.env.close()
        return [m.summary() for m in members]

    def _progress(self, t0: float, s0: int) -> None:
        if self.on_progress is None:
            return
        members = self.members
        rate = (sum(m.step for m in members) - s0) / max(time.perf_counter() - t0, 1e-9)
        recent = [r for m in members for r in m.recent]
        self.on_progress(Progress(min(m.step for m in members), members[0].recipe.train.budget, rate,
                                  float(np.mean(recent)) if recent else None, members[0].last_eval))

    def _collect(self, stack: StackedNets, collectors) -> list:
        """One rollout of every member: per step one vmapped student forward, one teacher forward
        per shared teacher over the members' concatenated observations, then each member's step."""
        # the vmapped forward is one grouped convolution over all P x n rows: oneDNN's side of the
        # rollout switch (measured on one thread, P = 16 x 8 copies: 10.8 ms oneDNN vs 15 ms native)
        rows = len(collectors) * collectors[0].n
        with torch.no_grad(), onednn(rows >= ONEDNN_MIN_BATCH):
            for _ in range(collectors[0].horizon):
                obs = [c.obs() for c in collectors]
                logits, value = stack(torch.stack(obs))
                t_logits = self._teacher_logits(collectors, obs)
                for i, c in enumerate(collectors):
                    c.step(logits[i], value[i], t_logits[i], lambda o, i=i: stack.member_forward(i, o)[1])
            _, last = stack(torch.stack([torch.as_tensor(c.cursor.obs, device=c.device) for c in collectors]))
        return [c.finish(last[i]) for i, c in enumerate(collectors)]

    @staticmethod
    def _teacher_logits(collectors, obs: list[torch.Tensor]) -> list[torch.Tensor | None]:
        out: list[torch.Tensor | None] = [None] * len(collectors)
        groups: dict[int, list[int]] = {}
        for i, c in enumerate(collectors):
            if c.run_teacher:
                groups.setdefault(id(c.teacher), []).append(i)
        for idx in groups.values():
            cat = torch.cat([obs[i] for i in idx])
            with onednn(cat.shape[0] >= ONEDNN_MIN_BATCH):
                logits = collectors[idx[0]].teacher.net.logits(cat)
            for i, part in zip(idx, logits.split([obs[i].shape[0] for i in idx])):
                out[i] = part
        return out

    def _update(self, stack: StackedNets, flats: list[dict[str, torch.Tensor]]) -> list:
        """``ppo.ppo_update`` for every member at once (see the module docstring)."""
        members = self.members
        cfg = members[0].recipe.ppo
        for m in members:
            for term in m.terms:
                term.begin_update(m.step)
        want = [any(t.needs_student_logits() for t in m.terms) for m in members]
        zero = torch.zeros((), device=flats[0]["action"].device)
        params = [stack.params[k] for k in stack.trainable]
        rows: list[list[torch.Tensor]] = [[] for _ in members]
        for _ in range(cfg.epochs):
            epochs = [epoch_minibatches(flat, cfg, m.generator) for m, flat in zip(members, flats)]
            for j in range(len(epochs[0])):
                mbs = [e[j] for e in epochs]
                outputs = stack.member_outputs([mb["observation"] for mb in mbs])
                total = None
                for i, (m, mb, (logits, value)) in enumerate(zip(members, mbs, outputs)):
                    out = m.loss.from_outputs(logits, value, mb)
                    loss, row = minibatch_loss(m.loss, out, mb, m.terms, logits if want[i] else None, m.step, zero)
                    total = loss if total is None else total + loss
                    rows[i].append(row)
                stack.optimizer.zero_grad(set_to_none=True)
                total.backward()
                if cfg.max_grad_norm is not None:
                    clip_grad_norm_per_member(params, cfg.max_grad_norm)
                stack.optimizer.step()
        return [average_stats(r) for r in rows]
