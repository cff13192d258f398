"""The radiance-predicting network: progressive feeding with residual blocks, one per
descriptor level from the coarsest to the finest, then three layers to
y = log(1 + L_i) at unit sun irradiance (docs/rpnn.md, "Network and training").

Besides the densities every block reads the network's scalar inputs: gamma (all
models) and, for conditioned models, the albedo and the Henyey-Greenstein g.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from .descriptor import POINTS_PER_LEVEL, Descriptor

# Scalar inputs a model can declare, in the order the blocks read them.
GAMMA_ONLY = ("gamma",)
CONDITIONED = ("gamma", "albedo", "g")
KNOWN_INPUTS = (GAMMA_ONLY, CONDITIONED)
# Albedo enters as -log(1 - albedo + eps) / -log(eps): the number of scattering orders
# that matter grows as 1 / (1 - albedo), so the input resolves 0.99 from 1.0 as well
# as 0.8 from 0.9 (0.23 at albedo 0.8, 0.66 at 0.99, 1 at 1.0).
ALBEDO_EPSILON = 1e-3


def albedo_feature(albedo: torch.Tensor) -> torch.Tensor:
    return torch.log(1.0 - albedo + ALBEDO_EPSILON) / math.log(ALBEDO_EPSILON)


@dataclass(frozen=True)
class NetworkConfig:
    levels: int = 10
    width: int = 200
    inputs: tuple[str, ...] = GAMMA_ONLY

    def as_dict(self) -> dict:
        return {"levels": self.levels, "width": self.width, "inputs": list(self.inputs)}

    @property
    def conditioned(self) -> bool:
        return "albedo" in self.inputs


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
        if config.inputs not in KNOWN_INPUTS:
            raise ValueError(f"network inputs {config.inputs} are none of {KNOWN_INPUTS}")
        self.config = config
        scalars = len(config.inputs)
        self.blocks = nn.ModuleList(_ResidualBlock(config.width, POINTS_PER_LEVEL + scalars)
                                    for _ in range(config.levels))
        w = config.width
        self.head = nn.Sequential(nn.ReLU(), nn.Linear(w, w), nn.ReLU(), nn.Linear(w, w), nn.ReLU(), nn.Linear(w, 1))

    def forward(self, densities: torch.Tensor, gamma: torch.Tensor, albedo: torch.Tensor | None = None,
                g: torch.Tensor | None = None) -> torch.Tensor:
        """log(1 + L_i) for (N, levels, 225) densities, (N,) gamma and, for a
        conditioned network, (N,) single-channel albedo and Henyey-Greenstein g."""
        if densities.shape[1:] != (self.config.levels, POINTS_PER_LEVEL):
            raise ValueError(f"descriptor has shape {tuple(densities.shape[1:])}, the network expects "
                             f"({self.config.levels}, {POINTS_PER_LEVEL})")
        scalars = [gamma]
        if self.config.conditioned:
            if albedo is None or g is None:
                raise ValueError("this network takes the albedo and g as inputs; pass both")
            scalars += [albedo_feature(albedo.to(densities.dtype)), g]
        extra = torch.stack([s.to(densities.dtype).expand(densities.shape[0]) for s in scalars], dim=-1)
        hidden = densities.new_zeros((densities.shape[0], self.config.width))
        for k in reversed(range(self.config.levels)):
            hidden = self.blocks[k](hidden, torch.cat([densities[:, k], extra], dim=-1))
        return self.head(hidden).squeeze(-1)

    def predict(self, descriptor: Descriptor, albedo: torch.Tensor | None = None,
                g: torch.Tensor | None = None) -> torch.Tensor:
        """L_i for unit irradiance, >= 0."""
        return torch.expm1(self(descriptor.densities, descriptor.gamma, albedo, g)).clamp_min(0.0)


def log_loss(output: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean of (output - log(1 + target))^2, output being the network's log(1 + L_i)."""
    return torch.mean((output - torch.log1p(target)) ** 2)


def gamma_deviance(output: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean Gamma deviance of 1 + L_i, output being the network's log(1 + L_i). Its
    minimiser is the mean of 1 + target; the log loss's is the geometric mean, which lies
    below the mean on heavy-tailed path-traced targets. Near the optimum it is half the log loss."""
    log_ratio = torch.log1p(target) - output
    return torch.mean(torch.exp(log_ratio) - 1.0 - log_ratio)


# The training objectives `rpnn train --loss` offers, and the factor from the log loss's
# noise floor (delta method) to theirs.
LOSSES = {"log": (log_loss, 1.0), "gamma": (gamma_deviance, 0.5)}
