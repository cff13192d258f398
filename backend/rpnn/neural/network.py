"""The radiance-predicting network: progressive feeding with residual blocks, one per
descriptor level from the coarsest to the finest, then three layers to
y = log(1 + L_i) at unit sun irradiance (docs/rpnn.md, "Network and training").
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from .descriptor import POINTS_PER_LEVEL, Descriptor


@dataclass(frozen=True)
class NetworkConfig:
    levels: int = 10
    width: int = 200

    def as_dict(self) -> dict:
        return asdict(self)


class _ResidualBlock(nn.Module):
    def __init__(self, width: int, inputs: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(width + inputs, width)
        self.fc2 = nn.Linear(width, width)

    def forward(self, hidden: torch.Tensor, level: torch.Tensor) -> torch.Tensor:
        return hidden + self.fc2(torch.relu(self.fc1(torch.cat([hidden, level], dim=-1))))


class RadiancePredictor(nn.Module):
    def __init__(self, config: NetworkConfig) -> None:
        super().__init__()
        self.config = config
        self.blocks = nn.ModuleList(_ResidualBlock(config.width, POINTS_PER_LEVEL + 1) for _ in range(config.levels))
        w = config.width
        self.head = nn.Sequential(nn.ReLU(), nn.Linear(w, w), nn.ReLU(), nn.Linear(w, w), nn.ReLU(), nn.Linear(w, 1))

    def forward(self, densities: torch.Tensor, gamma: torch.Tensor) -> torch.Tensor:
        """log(1 + L_i) for (N, levels, 225) densities and (N,) gamma."""
        if densities.shape[1:] != (self.config.levels, POINTS_PER_LEVEL):
            raise ValueError(f"descriptor has shape {tuple(densities.shape[1:])}, the network expects "
                             f"({self.config.levels}, {POINTS_PER_LEVEL})")
        hidden = densities.new_zeros((densities.shape[0], self.config.width))
        g = gamma[:, None].to(densities.dtype)
        for k in reversed(range(self.config.levels)):
            hidden = self.blocks[k](hidden, torch.cat([densities[:, k], g], dim=-1))
        return self.head(hidden).squeeze(-1)

    def predict(self, descriptor: Descriptor) -> torch.Tensor:
        """L_i for unit irradiance, >= 0."""
        return torch.expm1(self(descriptor.densities, descriptor.gamma)).clamp_min(0.0)


def log_loss(output: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean of (output - log(1 + target))^2, output being the network's log(1 + L_i)."""
    return torch.mean((output - torch.log1p(target)) ** 2)
