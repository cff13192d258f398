"""The RPNN renderer's sample plan: which pixels get a forced first scattering, how
many path-traced samples each network sample gets, and the explicit bounces `auto` picks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..scene.build import RenderScene
from ..tracing.image import DELTA_TRACKED, FORCED
from .kernels import camera_collisions

# Single-scattering samples per network sample: each costs a few percent of a network
# query, and the direct sun is the RPNN's main remaining noise (docs/rpnn.md, "Renderer").
DIRECT_SAMPLES = 8
# `auto` explicit bounces for the albedo-0.99 models: 1 from this many samples per pixel
# on, 0 below, where the bounce's extra noise dominated on their validation clouds
# (docs/rpnn.md, "Explicit bounces"). Conditioned models take 1 at every count: on
# held-out white clouds the network at the first collision is 4-8% too dark
# (docs/rpnn.md, "Explicit bounces at low sample counts").
AUTO_BOUNCE_SAMPLES = 128
# The pilot pass: pixels where any of its camera rays misses the cloud (halo, edges) get
# a forced first scattering; its sample indices start at PILOT_FIRST_SAMPLE, which no
# image uses, so the plan is independent of the image's samples and every pixel stays
# unbiased (docs/rpnn.md, "Sample plan").
THIN_PILOT_SAMPLES = 16
PILOT_FIRST_SAMPLE = 1 << 40


def explicit_bounces_for(samples: int, conditioned: bool) -> int:
    """The explicit bounces `auto` chooses for a render of `samples` samples per pixel
    with a conditioned model (albedo and g as inputs) or not."""
    return 1 if conditioned or samples >= AUTO_BOUNCE_SAMPLES else 0


def pilot_collisions(scene: RenderScene, seed: int, pilot_samples: int = THIN_PILOT_SAMPLES) -> np.ndarray:
    """(H, W) int64: how many of each pixel's `pilot_samples` pilot camera rays collided
    (sample indices from PILOT_FIRST_SAMPLE on, independent of every image sample)."""
    camera = scene.camera
    hit = np.zeros((camera.height, camera.width), dtype=np.bool_)
    position = np.zeros((camera.height, camera.width, 3))
    direction = np.zeros_like(position)
    collided = np.zeros(hit.shape, dtype=np.int64)
    none_forced, weight = np.zeros_like(hit), np.zeros(hit.shape)
    args, cam = scene.kernel_arguments(), camera.packed()
    for k in range(pilot_samples):
        camera_collisions(*args, cam, seed, PILOT_FIRST_SAMPLE + k, none_forced, hit, position, direction, weight)
        collided += hit
    return collided


def pixels_to_force(scene: RenderScene, seed: int) -> np.ndarray:
    """(H, W) bool: the pixels where any of the pilot's rays missed the cloud (its halo
    and edges), traced with a forced first scattering by the renderer's plan and by
    `rpnn bench rpnn`'s references."""
    return pilot_collisions(scene, seed) < THIN_PILOT_SAMPLES


@dataclass
class DirectSamplePlan:
    """Path-traced samples per network sample in every pixel, and the pixels (H, W)
    traced with a forced first scattering."""
    count: int
    forced: np.ndarray

    @property
    def estimators(self) -> np.ndarray:
        """The pixels' estimator codes for render_samples."""
        return np.where(self.forced, FORCED, DELTA_TRACKED).astype(np.int8)


def plan_direct_samples(scene: RenderScene, seed: int, direct_samples: int, adaptive: bool = True) -> DirectSamplePlan:
    """Adaptive (and direct_samples > 1; 1 is the paper's estimator, one shared
    collision): half `direct_samples` (at least 1) everywhere, forced where any pilot
    ray missed the cloud; else direct_samples everywhere, delta tracked."""
    if adaptive and direct_samples > 1:
        return DirectSamplePlan(max(1, direct_samples // 2), pixels_to_force(scene, seed))
    return DirectSamplePlan(direct_samples, np.zeros((scene.camera.height, scene.camera.width), dtype=np.bool_))
