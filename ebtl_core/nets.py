"""Actor-critic networks. Both heads read one trunk; ``forward`` returns RAW policy logits
(the energy score needs them) and the state value."""
from __future__ import annotations

import math

import torch
from torch import nn


class ActorCritic(nn.Module):
    """trunk -> (policy head -> logits, value head -> value). ``trunk`` is what fine-tuning freezes."""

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


class GridConvTrunk(nn.Module):
    """The widely used MiniGrid PPO encoder: three 2x2 convs (16-32-64) with a max-pool after the first.

    Input: (B, H, W, C) integer grid encodings, as MiniGrid returns them."""

    def __init__(self, obs_shape: tuple[int, int, int]):
        super().__init__()
        h, w, c = obs_shape
        self.convs = nn.Sequential(
            nn.Conv2d(c, 16, 2), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(16, 32, 2), nn.ReLU(),
            nn.Conv2d(32, 64, 2), nn.ReLU(),
            nn.Flatten(),
        )
        self.features = 64 * (((h - 1) // 2) - 2) * (((w - 1) // 2) - 2)
        if self.features <= 0:
            raise ValueError(f"grid observation {obs_shape} is too small for the 2x2 conv stack (needs >= 7x7)")

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.convs(obs.float().permute(0, 3, 1, 2))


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

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        obs = obs.float()
        return self.mlp(torch.cat([obs, self.relational(obs)], 1))


def build_actor_critic(arch: str, obs_shape: tuple[int, ...], num_actions: int, hidden: int = 64,
                       trunk_hidden: tuple[int, ...] = (256, 256)) -> ActorCritic:
    if arch == "auto":
        arch = "grid_conv" if len(obs_shape) == 3 else "mlp"
    if arch == "grid_conv":
        if len(obs_shape) != 3:
            raise ValueError(f"model.arch 'grid_conv' needs an (H, W, C) observation, got shape {obs_shape}")
        trunk: nn.Module = GridConvTrunk(obs_shape)  # type: ignore[arg-type]
    elif arch == "mlp":
        trunk = MLPTrunk(math.prod(obs_shape), trunk_hidden)
    elif arch == "overcooked":
        trunk = OvercookedTrunk(math.prod(obs_shape), trunk_hidden)
    else:
        raise ValueError(f"unknown model.arch {arch!r}; accepted: auto, grid_conv, mlp, overcooked")
    return ActorCritic(trunk, trunk.features, num_actions, hidden)


def masked_log_probs(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """log pi(.|s) restricted to valid actions (invalid ones get -inf), as TorchRL's MaskedCategorical."""
    return torch.log_softmax(logits.masked_fill(~mask, float("-inf")), dim=-1)
