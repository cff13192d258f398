"""The in-scattered radiance estimator L_i(x, w) with a confidence interval.

Two stages keep the estimate unbiased: a pilot batch estimates the variance and
fixes the sample count needed for the requested relative 95% half-width; the
reported mean and interval then come from fresh samples only, so the stopping
decision never depends on the samples being averaged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..scene.build import RenderScene
from .integrator import inscattered_samples

Z_95 = 1.959964


@dataclass
class InscatterEstimate:
    mean: np.ndarray  # (N, 3) L_i per point
    half_width: np.ndarray  # (N, 3) 95% confidence half-width of the mean
    samples: np.ndarray  # (N,) samples averaged per point (pilot excluded)


def _moments(scene_args, point_suns, points, directions, phases, counts, first, seed, max_bounces, direct_sky):
    n = points.shape[0]
    sums = np.zeros((n, 3))
    sums_sq = np.zeros((n, 3))
    values, majorants, rows, _, sky = scene_args
    inscattered_samples(values, majorants, rows, point_suns, sky, points, directions, phases, counts, seed, first,
                        max_bounces, sums, sums_sq, direct_sky=direct_sky)
    c = np.maximum(counts, 1)[:, None].astype(np.float64)
    mean = sums / c
    var = np.maximum(sums_sq / c - mean * mean, 0.0) * c / np.maximum(c - 1.0, 1.0)
    return mean, var


def estimate_inscattered(scene: RenderScene, points: np.ndarray, directions: np.ndarray, phases: np.ndarray,
                         max_bounces: int, seed: int = 0, relative_half_width: float | None = 0.02,
                         pilot_samples: int = 32, max_samples: int = 65536,
                         point_suns: np.ndarray | None = None, first_sample: int = 0,
                         direct_sky: bool = True) -> InscatterEstimate:
    """L_i at world `points` (N, 3) for rays travelling along unit `directions` (N, 3),
    with `phases` (N, PHASE_PARAMS) the phase function at each point, lit by the
    scene's suns or by per-point packed suns `point_suns` (N, S, 7).

    The sample count per point targets a 95% half-width of `relative_half_width`
    times the mean (on the channel mean), clamped to [pilot_samples, max_samples];
    points whose target exceeds max_samples report their wider interval. With
    relative_half_width None every point gets exactly max_samples samples.
    Samples are numbered from `first_sample`, so repeated calls (one per image
    sample) draw independent paths. `direct_sky` False leaves the sky's uncollided
    light at the points out, as the network's L_i leaves it out.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    directions = np.ascontiguousarray(directions, dtype=np.float64)
    phases = np.ascontiguousarray(phases, dtype=np.float64)
    n = points.shape[0]
    args = scene.kernel_arguments()
    if point_suns is None:
        point_suns = np.broadcast_to(scene.suns, (n,) + scene.suns.shape)
    point_suns = np.ascontiguousarray(point_suns, dtype=np.float64)
    first = np.full(n, first_sample, dtype=np.int64)
    if relative_half_width is None:
        counts = np.full(n, max_samples, dtype=np.int64)
        mean, var = _moments(args, point_suns, points, directions, phases, counts, first, seed, max_bounces,
                             direct_sky)
        return InscatterEstimate(mean, Z_95 * np.sqrt(var / counts[:, None]), counts)
    pilot = np.full(n, pilot_samples, dtype=np.int64)
    mean, var = _moments(args, point_suns, points, directions, phases, pilot, first, seed, max_bounces,
                         direct_sky)
    luminance_mean = mean.mean(axis=1)
    luminance_var = var.mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        needed = (Z_95 * np.sqrt(luminance_var) / (relative_half_width * luminance_mean)) ** 2
    needed = np.where(np.isfinite(needed), needed, pilot_samples)
    counts = np.clip(np.ceil(needed), pilot_samples, max_samples).astype(np.int64)
    mean, var = _moments(args, point_suns, points, directions, phases, counts, first + pilot, seed, max_bounces,
                         direct_sky)
    half_width = Z_95 * np.sqrt(var / counts[:, None])
    return InscatterEstimate(mean, half_width, counts)

