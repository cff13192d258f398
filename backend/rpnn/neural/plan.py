"""The RPNN renderer's sample plan: which pixels get a forced first scattering, how
many path-traced samples each network sample gets, and the explicit bounces `auto` picks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..scene.build import RenderScene
from ..tracing.image import DELTA_TRACKED, FORCED
from .kernels import camera_collisions

# Single-scattering samples per network sample: they cost a few percent of a network
# query each, and the direct sun is the RPNN's main remaining noise (measured in
# `rpnn bench chart`).
DIRECT_SAMPLES = 8
# From this many samples per pixel on, `auto` explicit bounces is 1, below it 0: on the
# bench's validation clouds one bounce has the lower FLIP on every cloud from 64 spp on
# and, with k6-w64 (a probe at 128 spp, independent bounce directions), a relMSE within
# 22% of the paper's estimator's (lower at 256; the stratified bounce lowers it by
# another 6-28%), while below 64 spp its extra noise dominates (docs/rpnn.md,
# "Explicit bounces").
AUTO_BOUNCE_SAMPLES = 128
# Path-traced samples per pixel follow where their noise shows (measured on the `rpnn
# bench rpnn` clouds, docs/rpnn.md "Direct samples per pixel" and "Forced first
# scattering"). Where the cloud does not cover a pixel fully (its thin halo, half of
# those frames, and its edges) delta tracking makes the path-traced orders, most of such
# a pixel's light, sparse hits: the noisiest part of the image in FLIP. Those pixels are
# traced with a forced first scattering instead (rpnn.tracing.forced: every ray meeting
# density scatters, weighted by its ratio-tracked collision estimate). On validation
# cloud 0 (one explicit bounce) 4 forced rays in every thin pixel cost 8.8 ms where 32
# delta-tracked ones cost 56 ms, and leave 0.21x their variance; in the edge pixels 4
# forced rays cost 5.3 ms against 8 delta-tracked ones' 9.9 ms at 0.83x the variance (on
# cloud 1 2.7x: one rule for both classes keeps the plan simple). In opaque pixels the
# two are equally efficient and the network's term carries the noise FLIP sees, so they
# keep delta tracking. The forced pixels' network queries are forced too: on cloud 1 10%
# more queries (7142 -> 7889 per sample) for a halo whose FLIP against a reference with
# a converged halo falls 0.025 -> 0.007 (docs/rpnn.md, "Forced network queries and a
# converged halo"). Every pixel gets half `direct_samples` (at least 1). A pilot pass
# classifies the pixels: THIN_PILOT_SAMPLES camera rays each, all collided: opaque, else
# forced. Its rays have sample indices from PILOT_FIRST_SAMPLE on, which no image uses,
# so the classes are independent of the image's samples and every pixel's estimate stays
# unbiased. Only with explicit bounces: the paper's estimator keeps delta tracking and
# one count everywhere (there the network's bias dominates the halo, and its
# measurements are unchanged).
THIN_PILOT_SAMPLES = 16
PILOT_FIRST_SAMPLE = 1 << 40

def explicit_bounces_for(samples: int) -> int:
    """The explicit bounces `auto` chooses for a render of `samples` samples per pixel."""
    return 1 if samples >= AUTO_BOUNCE_SAMPLES else 0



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
