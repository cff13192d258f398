"""Out-of-distribution detection for RPNN descriptors.

A model carries the mean and leading principal components of its training descriptors;
a descriptor's novelty score is its Mahalanobis distance inside that subspace plus its
normalised reconstruction error outside it. Samples scoring above the model's threshold
are path-traced instead (docs/rpnn.md, "Out-of-distribution fallback").
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

COMPONENTS = 16
THRESHOLD_QUANTILE = 0.999
FIT_POINTS = 60_000  # descriptors used for the components; as many again set the threshold
SCORE_BLOCK = 1024  # descriptors scored at once


@dataclass
class DescriptorDistribution:
    mean: torch.Tensor  # (D,) mean flattened descriptor
    basis: torch.Tensor  # (D, P) principal directions
    variance: torch.Tensor  # (P,) variance along each direction
    residual_scale: torch.Tensor  # () mean squared residual of training descriptors
    threshold: torch.Tensor  # () score above which a descriptor is out of distribution

    PREFIX = "ood."

    def score(self, densities: torch.Tensor) -> torch.Tensor:
        """(N,) novelty scores of descriptors (N, levels, 225)."""
        flat = densities.reshape(len(densities), -1)
        scores = torch.empty(len(flat), dtype=self.mean.dtype, device=flat.device)
        # In blocks whose temporaries stay in cache: about 5x faster than all rows at
        # once (a render pass's 10^4 descriptors make 50 MB temporaries), the same numbers.
        for start in range(0, len(flat), SCORE_BLOCK):
            centred = flat[start:start + SCORE_BLOCK].to(self.mean.dtype) - self.mean
            coordinates = centred @ self.basis
            # The basis is orthonormal, so |r|^2 = |centred|^2 - |coordinates|^2: no
            # back-projection into the descriptor space (half the cost at render time).
            squared = coordinates * coordinates
            residual = ((centred * centred).sum(dim=1) - squared.sum(dim=1)).clamp_min(0.0)
            scores[start:start + SCORE_BLOCK] = (squared / self.variance).sum(dim=1) + residual / self.residual_scale
        return scores

    def outside(self, densities: torch.Tensor) -> torch.Tensor:
        """(N,) True where a descriptor is out of the training distribution."""
        return self.score(densities) > self.threshold

    def to(self, device: torch.device | str) -> DescriptorDistribution:
        return DescriptorDistribution(*(t.to(device) for t in self.tensors().values()))

    def tensors(self) -> dict[str, torch.Tensor]:
        return {self.PREFIX + name: getattr(self, name) for name in
                ("mean", "basis", "variance", "residual_scale", "threshold")}

    @classmethod
    def from_tensors(cls, tensors: dict[str, torch.Tensor]) -> DescriptorDistribution:
        return cls(*(tensors[cls.PREFIX + name] for name in
                     ("mean", "basis", "variance", "residual_scale", "threshold")))


def fit_distribution(densities: torch.Tensor, components: int = COMPONENTS,
                     quantile: float = THRESHOLD_QUANTILE, seed: int = 0) -> DescriptorDistribution:
    """Fit on training descriptors (N, levels, 225): components from one random half
    (at most FIT_POINTS), the threshold from the other half, so it is a quantile of
    scores the fit has not seen."""
    flat = densities.reshape(len(densities), -1).float()
    if len(flat) < 8:
        raise ValueError(f"{len(flat)} descriptors are too few to fit a distribution (8 or more)")
    order = torch.randperm(len(flat), generator=torch.Generator().manual_seed(seed))
    half = min(len(flat) // 2, FIT_POINTS)
    fit, held_out = flat[order[:half]], flat[order[half:2 * half]]
    mean = fit.mean(dim=0)
    _, singular, directions = torch.linalg.svd(fit - mean, full_matrices=False)
    components = min(components, len(fit) - 1)  # centring removes one dimension
    variance = (singular[:components] ** 2 / (len(fit) - 1)).clamp_min(1e-12)
    basis = directions[:components].T.contiguous()
    centred = fit - mean
    residual = centred - (centred @ basis) @ basis.T
    residual_scale = (residual ** 2).sum(dim=1).mean().clamp_min(1e-12)
    distribution = DescriptorDistribution(mean, basis, variance, residual_scale, torch.tensor(0.0))
    distribution.threshold = torch.quantile(distribution.score(held_out), quantile)
    return distribution
