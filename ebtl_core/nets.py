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
    else:
        raise ValueError(f"unknown model.arch {arch!r}; accepted: auto, grid_conv, mlp")
    return ActorCritic(trunk, trunk.features, num_actions, hidden)


def masked_log_probs(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """log pi(.|s) restricted to valid actions (invalid ones get -inf), as TorchRL's MaskedCategorical."""
    return torch.log_softmax(logits.masked_fill(~mask, float("-inf")), dim=-1)
