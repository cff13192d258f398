"""Procedural clouds: blobby cumulus shapes eroded by fractal noise (the `cumulus` entry
of the generator registry, rpnn.volume.generators).
Coordinates: grid axis 0 = x, 1 = y, 2 = z (up); the grid spans [-1, 1]^3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class CloudShape:
    resolution: int = 128
    blobs: int = 16
    spread: float = 0.3  # horizontal scatter of blob centres
    radius: tuple[float, float] = (0.25, 0.5)
    base_height: float = -0.45  # flat cloud base (z)
    noise_amplitude: float = 0.35
    noise_octaves: int = 5
    edge_softness: float = 0.12


def fractal_noise(resolution: int, octaves: int, rng: np.random.Generator) -> torch.Tensor:
    """Value noise in about [-1, 1]: octaves of random lattices, trilinearly upsampled,
    halving amplitude as frequency doubles."""
    total = torch.zeros((resolution,) * 3)
    amplitude = 1.0
    norm = 0.0
    for octave in range(octaves):
        cells = 3 * 2 ** octave + 1
        lattice = torch.from_numpy(rng.uniform(-1.0, 1.0, (1, 1, cells, cells, cells)).astype(np.float32))
        total += amplitude * torch.nn.functional.interpolate(lattice, size=(resolution,) * 3, mode="trilinear",
                                                             align_corners=True)[0, 0]
        norm += amplitude
        amplitude *= 0.5
    return total / norm


def cumulus(shape: CloudShape, seed: int) -> np.ndarray:
    """A float32 density grid in [0, 1] of shape (resolution,)*3."""
    # On one torch thread: with two, torch.sqrt (2.13, CPU) sometimes returned one half of
    # the grid slightly off on its first call in a process (docs/rpnn.md, "Thread scaling").
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _cumulus(shape, seed)
    finally:
        torch.set_num_threads(previous_threads)


def _cumulus(shape: CloudShape, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = shape.resolution
    axis = torch.linspace(-1.0, 1.0, n)
    x, y, z = torch.meshgrid(axis, axis, axis, indexing="ij")
    field = torch.full((n, n, n), -1.0)
    for _ in range(shape.blobs):
        cx, cy = rng.normal(0.0, shape.spread, 2).clip(-0.55, 0.55)
        radius = rng.uniform(*shape.radius)
        # Bigger blobs toward the middle make a domed top.
        radius *= 1.0 - 0.5 * min(1.0, float(np.hypot(cx, cy)) / 0.6)
        cz = shape.base_height + radius * rng.uniform(0.6, 1.4)
        distance = torch.sqrt((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2)
        field = torch.maximum(field, 1.0 - distance / radius)
    field = field - torch.clamp((shape.base_height - z) * 8.0, min=0.0)
    field = field + shape.noise_amplitude * fractal_noise(n, shape.noise_octaves, rng) * torch.clamp(field + 0.5, 0, 1)
    density = torch.clamp(field / shape.edge_softness, 0.0, 1.0)
    density = density * density * (3.0 - 2.0 * density)  # smoothstep edge
    # Keep one empty voxel layer at the border so the cloud never touches the grid edge.
    density[[0, -1], :, :] = 0.0
    density[:, [0, -1], :] = 0.0
    density[:, :, [0, -1]] = 0.0
    return density.numpy().astype(np.float32)


def random_cloud_shape(rng: np.random.Generator, resolution: int) -> CloudShape:
    """The cumulus shapes rpnn datagen drew before the generator registry, written out
    draw by draw: the frozen reference that rpnn.volume.generators' cumulus entry must
    reproduce (tests/backend/test_generators.py)."""
    small = rng.uniform(0.1, 0.25)
    return CloudShape(
        resolution=resolution,
        blobs=int(rng.integers(3, 25)),
        spread=float(rng.uniform(0.1, 0.4)),
        radius=(small, small + float(rng.uniform(0.1, 0.35))),
        base_height=float(rng.uniform(-0.6, -0.2)),
        noise_amplitude=float(rng.uniform(0.1, 0.5)),
        noise_octaves=int(rng.integers(2, 6)),
        edge_softness=float(rng.uniform(0.05, 0.3)),
    )
