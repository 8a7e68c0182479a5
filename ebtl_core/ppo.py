"""PPO update: a clipped-PPO loss on the plain actor-critic (the maths of TorchRL 0.14's
``ClipPPOLoss``, op for op) and TorchRL's GAE, with EBTL's off-policy correction (paper eq. 3).

Off-policy correction. The rollout stores, as ``action_log_prob`` (the sample log-prob), the
log-prob of whichever policy acted: the student's at collection time on student steps, the
teacher's on teacher steps. The ratio exp(log pi_S - action_log_prob) is then pi_S/pi_old on
student steps and pi_S/pi_T on teacher steps, clipped to [1-eps, 1+eps] as usual. The value loss is
weighted per sample by the same ratio, DETACHED and evaluated at the start of the update
(pi_old/pi_behaviour: exactly 1 on student steps, pi_old/pi_T on teacher steps), then clamped to at
most ``ppo.value_ratio_max``. Advantages come from GAE on the stored values and are not reweighted.

Why not ``ClipPPOLoss`` itself: on our small networks its TensorDict and distribution plumbing cost
about as much as the network's own work. ``PPOLoss`` below performs the same tensor operations in
the same order (masked log-softmax as ``MaskedCategorical`` builds it, log-prob through
``cross_entropy``, the masked entropy, the clipped surrogate via stack + min, value clipping via
maximum), so losses and gradients are bit-identical to ``ClipPPOLoss(reduction="none")``
(tests/test_ppo.py checks it with ``torch.equal``).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torchrl.objectives.value.functional import generalized_advantage_estimate

from ebtl_core.nets import ActorCritic

#: ClipPPOLoss's advantage-standardisation floor (torchrl._utils._standardize: float32 resolution)
_STD_EPS = torch.finfo(torch.float).resolution


class PPOLoss:
    """The per-sample clipped-PPO loss of one minibatch. The coefficients are float32 tensors, as
    ClipPPOLoss keeps them (buffers), so every product rounds the same way."""

    def __init__(self, cfg, device: torch.device | str = "cpu"):
        def t(x):
            return torch.tensor(x, device=device)
        eps = t(cfg.clip_epsilon)
        self.clip_low, self.clip_high = (-eps).log1p(), eps.log1p()   # bounds on the log-ratio
        self.neg_entropy_coef = -t(cfg.entropy_coef)
        self.vf_coef = t(cfg.vf_coef) if cfg.vf_coef > 0 else None   # ClipPPOLoss drops the critic at 0
        self.vf_clip = t(cfg.vf_clip) if cfg.vf_clip is not None else None
        self.normalize_advantage = cfg.normalize_advantage

    def __call__(self, net: ActorCritic, mb: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Per-sample ``loss_objective``, ``loss_critic`` (vf_coef included, not yet weighted) and
        ``loss_entropy`` as [B] tensors; ``entropy``, ``clip_fraction``, ``kl_approx`` as detached
        means; ``logits`` (raw, with grad)."""
        logits, value = net(mb["observation"])
        return self.from_outputs(logits, value, mb)

    def from_outputs(self, logits: torch.Tensor, value: torch.Tensor, mb: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The loss of ``__call__`` from the network's outputs on ``mb["observation"]`` (a population
        computes them for all its members in one batched forward)."""
        advantage = mb["advantage"].unsqueeze(-1)
        if self.normalize_advantage and advantage.numel() > 1:
            advantage = (advantage - advantage.mean()) / advantage.std().clamp_min(_STD_EPS)
        mask = mb["action_mask"]
        # MaskedCategorical(logits, mask): masked_fill, then Categorical's normalisation
        masked = logits.masked_fill(~mask, float("-inf"))
        logp_all = masked - masked.logsumexp(dim=-1, keepdim=True)
        log_prob = -F.cross_entropy(logp_all, mb["action"], reduction="none")
        log_prob = torch.where(torch.isfinite(log_prob), log_prob, float("-inf"))
        prev = mb["action_log_prob"]
        log_weight = (log_prob - prev).unsqueeze(-1)
        kl_approx = (prev - log_prob).unsqueeze(-1)
        gain1 = log_weight.exp() * advantage
        log_weight_clip = log_weight.clamp(self.clip_low, self.clip_high)
        clip_fraction = (log_weight_clip != log_weight).to(log_weight.dtype).mean()
        gain2 = log_weight_clip.exp() * advantage
        # stack + min as ClipPPOLoss (on ties, i.e. unclipped ratios, min sends the whole gradient to one
        # side where torch.minimum would send half to each: the same sum but for subnormals)
        gain = torch.stack([gain1, gain2], -1).min(dim=-1).values
        out = {"loss_objective": (-gain).squeeze(-1), "clip_fraction": clip_fraction,
               "kl_approx": kl_approx.detach().mean(), "logits": logits}
        # MaskedCategorical.entropy over the valid actions
        lp = torch.masked_fill(logp_all, (~mask) | (~logp_all.isfinite()), torch.finfo(logp_all.dtype).min)
        lp = lp - lp.logsumexp(-1, keepdim=True)
        entropy = (-(lp * lp.exp()).sum(-1)).unsqueeze(-1)
        out["entropy"] = entropy.detach().mean()
        out["loss_entropy"] = (self.neg_entropy_coef * entropy).squeeze(-1)
        if self.vf_coef is not None:
            target, value = mb["value_target"].unsqueeze(-1), value.unsqueeze(-1)
            loss_value = F.mse_loss(target, value, reduction="none")
            if self.vf_clip is not None:
                old = mb["state_value"].unsqueeze(-1)
                clipped = (value - old).clamp(-self.vf_clip, self.vf_clip)
                loss_value = torch.maximum(loss_value, F.mse_loss(target, old + clipped, reduction="none"))
            out["loss_critic"] = (self.vf_coef * loss_value).squeeze(-1)
        return out


def gae(cfg, value: torch.Tensor, next_value: torch.Tensor, reward: torch.Tensor,
        done: torch.Tensor, terminated: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """TorchRL's GAE over [T, N] tensors; returns (advantage, value_target) as [T, N].

    ``next_value`` is V(s_{t+1}) with V(final observation) on truncated steps, so time limits
    bootstrap and only true terminations cut the return."""
    def tn1(x):  # [T, N] -> [N, T, 1], the layout the functional expects with time_dim=-2
        return x.transpose(0, 1).unsqueeze(-1)
    adv, target = generalized_advantage_estimate(
        cfg.gamma, cfg.gae_lambda, tn1(value), tn1(next_value), tn1(reward), tn1(done), tn1(terminated), time_dim=-2
    )
    return adv.squeeze(-1).transpose(0, 1), target.squeeze(-1).transpose(0, 1)


def make_optimizer(net: ActorCritic, cfg) -> torch.optim.Optimizer:
    """Adam over the trainable parameters; foreach (multi-tensor) steps give the same numbers as
    the single-tensor loop in fewer ops (tests/test_ppo.py checks both)."""
    return torch.optim.Adam([p for p in net.parameters() if p.requires_grad], lr=cfg.lr, foreach=True)


def restore_optimizer(optimizer: torch.optim.Optimizer, state: dict) -> None:
    """Load a checkpoint's optimizer state, keeping this optimizer's implementation choice (a saved
    param group carries its own ``foreach``/``fused`` flags, and checkpoints written before
    ``make_optimizer`` chose one say ``None``)."""
    keep = [{k: g.get(k) for k in ("foreach", "fused")} for g in optimizer.param_groups]
    optimizer.load_state_dict(state)
    for group, flags in zip(optimizer.param_groups, keep):
        group.update(flags)


@dataclass
class UpdateStats:
    loss_objective: float
    loss_critic: float
    loss_entropy: float
    loss_extra: float
    entropy: float
    clip_fraction: float
    kl_approx: float

    def as_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


class _Minibatch(Mapping):
    """The minibatch the loss terms see: a key is gathered from the batch in the epoch's shuffled
    order on first read (minibatches are slices of that gather), so the update pays only for the
    keys something reads; plugins may still read any batch key."""

    def __init__(self, batch: dict[str, torch.Tensor], perm: torch.Tensor, sl: slice, shuffled: dict):
        self._batch, self._perm, self._sl, self._shuffled = batch, perm, sl, shuffled
        self._rows: dict[str, torch.Tensor] = {}

    def __getitem__(self, key: str) -> torch.Tensor:
        rows = self._rows.get(key)
        if rows is None:
            full = self._shuffled.get(key)
            if full is None:
                full = self._shuffled[key] = self._batch[key][self._perm]
            rows = self._rows[key] = full[self._sl]
        return rows

    def __iter__(self):
        return iter(self._batch)

    def __len__(self) -> int:
        return len(self._batch)


_STATS = tuple(UpdateStats.__dataclass_fields__)


def minibatch_loss(loss_fn: PPOLoss, out: dict[str, torch.Tensor], mb: Mapping[str, torch.Tensor], terms,
                   logits: torch.Tensor | None, global_step: int, zero: torch.Tensor,
                   extra_logits: dict[int, torch.Tensor] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """One minibatch's scalar loss from the PPO loss's outputs ``out`` and the loss terms (``logits``:
    the student's, with grad, for terms that need them; ``extra_logits``: term index -> the logits
    of the rows its ``extra_inputs`` gave), and its statistics row (detached, in ``UpdateStats``
    order)."""
    loss_objective = out["loss_objective"].mean()
    loss_entropy = out["loss_entropy"].mean()
    if "loss_critic" in out:
        loss_critic = (mb["value_weight"] * out["loss_critic"]).mean()
        loss = loss_objective + loss_critic + loss_entropy
    else:  # vf_coef = 0: no critic term at all
        loss_critic, loss = zero, loss_objective + loss_entropy
    extra = None
    for i, term in enumerate(terms):
        if extra_logits and i in extra_logits:
            part = term.extra_loss(logits, mb, global_step, extra_logits=extra_logits[i])
        else:
            part = term.extra_loss(logits, mb, global_step)
        if part is not None:
            extra = part if extra is None else extra + part
    if extra is not None:
        loss = loss + extra
    row = torch.stack([loss_objective.detach(), loss_critic.detach(), loss_entropy.detach(),
                       extra.detach() if extra is not None else zero, out["entropy"],
                       out["clip_fraction"].detach(), out["kl_approx"]])
    return loss, row


def epoch_minibatches(batch: dict[str, torch.Tensor], cfg, generator: torch.Generator):
    """One epoch's minibatches (``_Minibatch`` views), the permutation drawn from ``generator``."""
    size = batch["action"].shape[0]
    perm = torch.randperm(size, generator=generator).to(batch["action"].device)
    shuffled: dict[str, torch.Tensor] = {}
    return [_Minibatch(batch, perm, slice(start, start + cfg.minibatch_size), shuffled)
            for start in range(0, size, cfg.minibatch_size)]


def average_stats(rows: list[torch.Tensor]) -> UpdateStats:
    """The update's statistics: the minibatch rows read in one sync, averaged in minibatch order."""
    if not rows:
        return UpdateStats(**dict.fromkeys(_STATS, 0.0))
    sums = dict.fromkeys(_STATS, 0.0)
    for row in torch.stack(rows).tolist():
        for k, v in zip(_STATS, row):
            sums[k] += v
    return UpdateStats(**{k: v / len(rows) for k, v in sums.items()})


def ppo_update(loss_fn: PPOLoss, optimizer: torch.optim.Optimizer, net: ActorCritic, batch: dict[str, torch.Tensor],
               cfg, generator: torch.Generator, terms=(), global_step: int = 0) -> UpdateStats:
    """``epochs`` passes of shuffled minibatches over a flat batch.

    ``batch`` holds flat [B, ...] tensors: observation, action_mask, action, action_log_prob,
    advantage, value_target, state_value, value_weight (+ whatever the loss terms read).
    ``terms`` are loss terms (``methods.base.LossTerm``: the method, the energy regularisation);
    each minibatch adds, in order, every ``term.extra_loss(logits, minibatch, global_step)`` that is
    not None, ``logits`` being the student's (with grad, the PPO loss's own) when some term needs
    them.

    One forward per minibatch: the network's parameter-free input transform (``net.inputs``: the
    Overcooked features) is computed once for the whole batch; rows a term asks for
    (``extra_inputs``: the energy loss's ID and OOD states) are appended to the minibatch's rows,
    their logits handed to that term (the value head reads the minibatch's rows only). Forward
    values are those of separate forwards, bit for bit (dense layers are row-wise); the gradients
    differ from separate forwards in the last bits (one sum over all rows).

    The statistics are kept as tensors and read once per update (one sync, not seven per
    minibatch), then averaged in Python floats in minibatch order."""
    terms = list(terms)
    for term in terms:
        term.begin_update(global_step)
    want_logits = any(t.needs_student_logits() for t in terms)
    asks = [(i, t.extra_inputs) for i, t in enumerate(terms) if getattr(t, "extra_inputs", None) is not None]
    params = [p for p in net.parameters() if p.requires_grad]
    zero = torch.zeros((), device=batch["action"].device)
    inputs = net.inputs(batch["observation"])
    key = "observation"
    if inputs is not batch["observation"]:
        batch, key = {**batch, "net_input": inputs}, "net_input"
    rows: list[torch.Tensor] = []
    for _ in range(cfg.epochs):
        for mb in epoch_minibatches(batch, cfg, generator):
            x = mb[key]
            n = x.shape[0]
            extra = [(i, rows_i) for i, ask in asks if (rows_i := ask(mb, global_step)) is not None]
            if extra:
                x = torch.cat([x, *(r for _, r in extra)])
            logits, value = net.from_inputs(x, value_rows=n)
            extra_logits = None
            if extra:
                parts = logits[n:].split([r.shape[0] for _, r in extra])
                extra_logits = {i: part for (i, _), part in zip(extra, parts)}
                logits = logits[:n]
            out = loss_fn.from_outputs(logits, value, mb)
            loss, row = minibatch_loss(loss_fn, out, mb, terms, logits if want_logits else None, global_step, zero,
                                       extra_logits)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.max_grad_norm is not None:
                torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
            optimizer.step()
            rows.append(row)
    return average_stats(rows)
