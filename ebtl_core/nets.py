"""Actor-critic networks. Both heads read one trunk; ``forward`` returns RAW policy logits
(the energy score needs them) and the state value.

Every network is an :class:`ActorCritic`: ``trunk`` (what both heads read), ``policy_head`` and
``value_head``; ``model.arch: towers`` puts a whole conv tower inside each head and makes the trunk
the parameter-free input layout, so the same three pieces (and the PPO loss built from them) fit it."""
from __future__ import annotations

import math

import torch
from torch import nn


class ActorCritic(nn.Module):
    """trunk -> (policy head -> logits, value head -> value). ``trunk`` is what fine-tuning freezes."""

    #: the ``model.arch`` that built it (``build_actor_critic`` sets it; for error messages)
    arch: str = "custom"

    def __init__(self, trunk: nn.Module, features: int, num_actions: int, hidden: int = 64):
        super().__init__()
        self.trunk = trunk
        self.policy_head = nn.Sequential(nn.Linear(features, hidden), nn.Tanh(), nn.Linear(hidden, num_actions))
        self.value_head = nn.Sequential(nn.Linear(features, hidden), nn.Tanh(), nn.Linear(hidden, 1))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.trunk(obs)
        return self.policy_head(h), self.value_head(h).squeeze(-1)

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        return self.policy_head(self.trunk(obs))

    def inputs(self, obs: torch.Tensor) -> torch.Tensor:
        """The trunk's parameter-free input transform of a batch of observations, what
        :meth:`from_inputs` reads: a trunk with ``prepare`` / ``body`` (the dense trunks: the flat
        float vector; Overcooked's: with its 29 added features) computes it once for a whole update
        batch instead of in every minibatch; other trunks get the observation itself."""
        prepare = getattr(self.trunk, "prepare", None)
        return obs if prepare is None else prepare(obs)

    def from_inputs(self, x: torch.Tensor, value_rows: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``forward`` of rows of :meth:`inputs` (the same numbers: ``forward(obs)`` is
        ``from_inputs(inputs(obs))``). ``value_rows``: the value head reads only the first that many
        rows (the PPO update appends rows that only a loss term's logits need)."""
        body = getattr(self.trunk, "body", None)
        h = self.trunk(x) if body is None else body(x)
        return self.policy_head(h), self.value_head(h if value_rows is None else h[:value_rows]).squeeze(-1)

    def encoder_parameters(self) -> list[nn.Parameter]:
        """What fine-tuning freezes (``transfer.finetune.freeze_trunk``): the shared trunk."""
        return list(self.trunk.parameters())


def tanh_saturation(net: ActorCritic, obs: torch.Tensor, threshold: float = 0.999) -> float:
    """Share of the policy head's tanh activations beyond ``threshold`` in magnitude over ``obs``;
    NaN for a head without tanh (``model.arch: towers``). At 1.0 the head's hidden layer can no
    longer learn (a saturated tanh passes no gradient); where each unit also has one sign on every
    state, the logits no longer depend on the state (what m_in = 15 did to some energy teachers,
    docs/results.md)."""
    tanhs = [m for m in net.policy_head.modules() if isinstance(m, nn.Tanh)]
    if not tanhs:
        return float("nan")
    saturated: list[torch.Tensor] = []
    hooks = [m.register_forward_hook(lambda _m, _i, out: saturated.append((out.abs() > threshold).flatten())) for m in tanhs]
    try:
        with torch.no_grad():
            net.logits(obs)
    finally:
        for h in hooks:
            h.remove()
    return float(torch.cat(saturated).float().mean())


def grid_conv_stack(channels: int) -> nn.Sequential:
    """Three 2x2 convs (16-32-64) with a max-pool after the first, flattened: the MiniGrid encoder."""
    return nn.Sequential(
        nn.Conv2d(channels, 16, 2), nn.ReLU(), nn.MaxPool2d(2),
        nn.Conv2d(16, 32, 2), nn.ReLU(),
        nn.Conv2d(32, 64, 2), nn.ReLU(),
        nn.Flatten(),
    )


def grid_conv_features(obs_shape: tuple[int, int, int]) -> int:
    """Width of :func:`grid_conv_stack`'s output on an (H, W, C) grid (64 x 2 x 2 = 256 on 9x9)."""
    h, w, _ = obs_shape
    features = 64 * (((h - 1) // 2) - 2) * (((w - 1) // 2) - 2)
    if features <= 0:
        raise ValueError(f"grid observation {obs_shape} is too small for the 2x2 conv stack (needs >= 7x7)")
    return features


class GridConvTrunk(nn.Module):
    """The widely used MiniGrid PPO encoder: three 2x2 convs (16-32-64) with a max-pool after the first.

    Input: (B, H, W, C) integer grid encodings, as MiniGrid returns them."""

    def __init__(self, obs_shape: tuple[int, int, int]):
        super().__init__()
        self.features = grid_conv_features(obs_shape)
        self.convs = grid_conv_stack(obs_shape[2])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.convs(obs.float().permute(0, 3, 1, 2))


class GridInput(nn.Module):
    """(B, H, W, C) integer grid -> (B, C, H, W) floats: the towers' shared, parameter-free trunk."""

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return obs.float().permute(0, 3, 1, 2)


class ConvTower(nn.Module):
    """One tower of ``model.arch: towers``: its own conv stack, then one linear layer."""

    def __init__(self, channels: int, features: int, outputs: int):
        super().__init__()
        self.convs = grid_conv_stack(channels)
        self.out = nn.Linear(features, outputs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.convs(x))


class TowersActorCritic(ActorCritic):
    """``model.arch: towers``, the paper's GridWorld network (appendix Fig. 8a as a public
    reproduction read it): separate actor and critic conv towers (each the 16-32-64 stack), each
    with a linear head, nothing shared. 23,144 parameters on the 9x9x3 MiniGrid observation with 7
    actions (25,704 on an 11x11 grid: the paper's "about 25.7K"), against grid_conv's 43,960.

    As an ActorCritic: ``trunk`` = the input layout (no parameters), ``policy_head`` = actor tower,
    ``value_head`` = critic tower, so code that runs trunk -> heads computes exactly ``forward``.
    Fine-tuning freezes both towers' convs (the paper: "convolutional layers are frozen")."""

    def __init__(self, obs_shape: tuple[int, int, int], num_actions: int):
        nn.Module.__init__(self)
        features = grid_conv_features(obs_shape)
        self.trunk = GridInput()
        self.policy_head = ConvTower(obs_shape[2], features, num_actions)
        self.value_head = ConvTower(obs_shape[2], features, 1)

    def encoder_parameters(self) -> list[nn.Parameter]:
        return [*self.policy_head.convs.parameters(), *self.value_head.convs.parameters()]


class MLPTrunk(nn.Module):
    """Dense encoder for flat observations (Overcooked)."""

    def __init__(self, obs_dim: int, hidden: tuple[int, ...] = (256, 256)):
        super().__init__()
        layers: list[nn.Module] = []
        last = obs_dim
        for width in hidden:
            layers += [nn.Linear(last, width), nn.ReLU()]
            last = width
        self.layers = nn.Sequential(*layers)
        self.features = last

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.layers(obs.float())

    def prepare(self, obs: torch.Tensor) -> torch.Tensor:
        return obs.float()

    def body(self, x: torch.Tensor) -> torch.Tensor:
        return self.layers(x)


class OvercookedTrunk(nn.Module):
    """The Overcooked observation plus where things are relative to the agent, then the MLP trunk.

    Station cells are drawn anew at every reset, and the flat observation (docs/overcooked.md) says
    where the agent is and where each station is as two separate one-hots; a plain MLP must learn
    every (agent cell, station cell) pair to know which way to walk, and with the paper's PPO
    settings it does not within millions of steps. This trunk adds, with no parameters, what
    overcooked-ai's own featurisation gives an MLP: for each of the 7 counter channels (onion /
    tomato / fish dispenser, pot, dish dispenser, serving station, dish on a counter) the offset
    (d_row, d_col) / max(H, W) from the agent to the mean position of the cells showing it (exactly
    one cell for a station) and a present flag, and the 7 channels of the counter cell the agent
    faces plus a "faces a counter" flag: 29 features, concatenated to the raw vector, so the dense
    layers take 182 + 29 = 211 (Simple) or 257 + 29 = 286 (Ring) inputs.

    The layout is recognised from the observation length (182 Simple, 257 Ring).
    """

    EXTRA = 7 * 3 + 8

    def __init__(self, obs_dim: int, hidden: tuple[int, ...] = (256, 256)):
        super().__init__()
        from ebtl_core.envs.overcooked import LAYOUTS, NUM_COUNTER_CHANNELS, get_layout, obs_size, obs_slices
        names = [n for n in LAYOUTS if obs_size(n) == obs_dim]
        if not names:
            sizes = ", ".join(f"{n} {obs_size(n)}" for n in LAYOUTS)
            raise ValueError(f"model.arch 'overcooked' needs an Overcooked observation ({sizes}), got length {obs_dim}")
        lay = get_layout(names[0])
        parts = obs_slices(names[0])
        self.layout = names[0]
        self.num_floor, self.num_counters, self.channels = lay.num_floor, lay.num_counters, NUM_COUNTER_CHANNELS
        self.counters, self.facing = parts["counters"], parts["facing"]
        scale = float(max(lay.height, lay.width))
        self.register_buffer("floor_rc", torch.tensor(lay.floor, dtype=torch.float32) / scale, persistent=False)
        self.register_buffer("counter_rc", torch.tensor(lay.counters, dtype=torch.float32) / scale, persistent=False)
        # counter cell faced from floor cell f with facing d (num_counters = none), from the env's own table
        self.register_buffer("faced", torch.as_tensor(lay.face[:, :, 5].copy(), dtype=torch.long), persistent=False)
        self.mlp = MLPTrunk(obs_dim + self.EXTRA, hidden)
        self.features = self.mlp.features

    def relational(self, obs: torch.Tensor) -> torch.Tensor:
        """The 29 added features of a batch of flat observations."""
        b, q = obs.shape[0], self.num_counters
        agent_rc = obs[:, :self.num_floor] @ self.floor_rc                               # [B, 2]
        cnt = obs[:, self.counters].reshape(b, q, self.channels)                         # [B, Q, 7]
        count = cnt.sum(1)                                                               # [B, 7]
        present = (count > 0).to(obs.dtype)
        mean_rc = torch.einsum("bqk,qd->bkd", cnt, self.counter_rc) / count.clamp(min=1)[..., None]
        offset = (mean_rc - agent_rc[:, None]) * present[..., None]                      # [B, 7, 2]
        cell = self.faced[obs[:, :self.num_floor].argmax(1), obs[:, self.facing].argmax(1)]  # [B]
        faces = cell < q
        faced = cnt[torch.arange(b, device=obs.device), cell.clamp(max=q - 1)] * faces[:, None]
        return torch.cat([offset.flatten(1), present, faced, faces[:, None].to(obs.dtype)], 1)

    def prepare(self, obs: torch.Tensor) -> torch.Tensor:
        """The dense layers' input: the observation and its 29 features (no parameters, so the PPO
        update computes it once per batch, not in every minibatch: ``ActorCritic.inputs``)."""
        obs = obs.float()
        return torch.cat([obs, self.relational(obs)], 1)

    def body(self, x: torch.Tensor) -> torch.Tensor:
        return self.mlp.layers(x)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.body(self.prepare(obs))


#: the built-in networks (``recipe.BUILTIN_ARCHS``); an env family may bring more (``EnvFamily.networks``)
ARCHS = ("auto", "grid_conv", "towers", "mlp", "overcooked")


def build_actor_critic(arch: str, obs_shape: tuple[int, ...], num_actions: int, hidden: int = 64,
                       trunk_hidden: tuple[int, ...] = (256, 256)) -> ActorCritic:
    """The network of ``model.arch`` (``hidden``: head width; ``towers`` has linear heads and ignores it)."""
    if arch == "auto":
        arch = "grid_conv" if len(obs_shape) == 3 else "mlp"
    if arch == "towers":
        if len(obs_shape) != 3:
            raise ValueError(f"model.arch 'towers' needs an (H, W, C) observation, got shape {obs_shape}")
        net: ActorCritic = TowersActorCritic(obs_shape, num_actions)  # type: ignore[arg-type]
        net.arch = arch
        return net
    if arch == "grid_conv":
        if len(obs_shape) != 3:
            raise ValueError(f"model.arch 'grid_conv' needs an (H, W, C) observation, got shape {obs_shape}")
        trunk: nn.Module = GridConvTrunk(obs_shape)  # type: ignore[arg-type]
    elif arch == "mlp":
        trunk = MLPTrunk(math.prod(obs_shape), trunk_hidden)
    elif arch == "overcooked":
        trunk = OvercookedTrunk(math.prod(obs_shape), trunk_hidden)
    else:
        from ebtl_core.envs import networks
        build = networks().get(arch)   # a network an env family brings (EnvFamily.networks)
        if build is None:
            raise ValueError(f"unknown model.arch {arch!r}; accepted: {', '.join([*ARCHS, *networks()])}")
        net = build(tuple(obs_shape), num_actions, hidden, tuple(trunk_hidden))
        net.arch = arch
        return net
    net = ActorCritic(trunk, trunk.features, num_actions, hidden)
    net.arch = arch
    return net


def weights_mismatch(student: nn.Module, teacher: nn.Module) -> str | None:
    """None when the teacher's weights load into the student (same tensor names and shapes), else
    the first difference in words (a caller refuses in one line instead of torch's many)."""
    a, b = student.state_dict(), teacher.state_dict()
    missing, extra = [k for k in a if k not in b], [k for k in b if k not in a]
    if missing or extra:
        return f"the networks have different layers ({(missing or extra)[0]!r} is in only one)"
    for k in a:
        if a[k].shape != b[k].shape:
            return f"{k!r} is {tuple(b[k].shape)} in the teacher but {tuple(a[k].shape)} in the student"
    return None


def masked_log_probs(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """log pi(.|s) restricted to valid actions (invalid ones get -inf), as TorchRL's MaskedCategorical."""
    return torch.log_softmax(logits.masked_fill(~mask, float("-inf")), dim=-1)
