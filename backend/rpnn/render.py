"""Render a scene with the path tracer: sample passes, progress, cancel, EXR out."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .scene.build import RenderScene
from .tracing.image import DELTA_TRACKED, FORCED, SKIPPED, render_samples
from .tracing.pacing import Pacer

# progress(samples_done, samples_total) -> None, called after every chunk of pixels, so
# samples_done may be fractional; raise to cancel (e.g. KeyboardInterrupt).
Progress = Callable[[float, int], None]


@dataclass
class RenderResult:
    rgba: np.ndarray  # (H, W, 4) float32: mean radiance and alpha
    seconds: float  # wall time of the sample passes
    paths: int  # camera paths traced
    fallback: np.ndarray | None = None  # RPNN only: (H, W) fraction of network samples path-traced instead
    fallback_fraction: float = 0.0  # RPNN only: of the network samples that hit a volume, the fraction path-traced
    parts: dict[str, np.ndarray] | None = None  # RPNN only: (H, W, 3) float32 parts whose sum is rgba's RGB

    def extra_channels(self) -> dict[str, np.ndarray]:
        """The EXR channels beside RGBA: 'fallback' and each part's '<part>_R/_G/_B' (no layer
        prefix: see image_io.write_exr)."""
        channels = {} if self.fallback is None else {"fallback": self.fallback}
        for name, rgb in (self.parts or {}).items():
            channels.update({f"{name}_{c}": rgb[..., i] for i, c in enumerate("RGB")})
        return channels


def render_path_traced(scene: RenderScene, samples: int, seed: int, max_bounces: int,
                       progress: Progress | None = None, batch: int = 1,
                       previous: tuple[np.ndarray, int] | None = None,
                       estimators: np.ndarray | None = None) -> RenderResult:
    """Mean of `samples` paths per pixel. Samples are added in passes of `batch`;
    the image depends only on (scene, samples, seed, estimators), not on the batching.
    `previous` = (image, m): the render of the first m samples with this seed; only
    samples m..samples are traced (a reference refined without starting over).
    `estimators` (H, W) int8 codes of rpnn.tracing.image: how each pixel is traced
    (default: delta tracking everywhere, the path tracer's estimator; SKIPPED pixels
    are not traced: black, or what `previous` holds there scaled by m / samples, so a
    continuation takes the codes its previous image was traced with; FORCED pixels
    need a scene of one volume)."""
    camera = scene.camera
    accum = np.zeros((camera.height, camera.width, 4), dtype=np.float64)
    done = 0
    if previous is not None:
        image, done = previous
        if image.shape != accum.shape or not 0 < done <= samples:
            raise ValueError(f"cannot continue a {image.shape[1]}x{image.shape[0]} image of {done} samples "
                             f"to {samples} samples at {camera.width}x{camera.height}")
        accum += image.astype(np.float64) * done
    first = done
    args = scene.kernel_arguments()
    cam = camera.packed()
    if estimators is None:
        estimators = np.full((camera.height, camera.width), DELTA_TRACKED, dtype=np.int8)
    elif estimators.shape != (camera.height, camera.width) or estimators.dtype != np.int8:
        raise ValueError(f"estimators must be ({camera.height}, {camera.width}) int8 codes, not "
                         f"{estimators.shape} {estimators.dtype}")
    if len(scene.media) != 1 and np.any(estimators == FORCED):
        raise ValueError(f"a forced first scattering traces one volume, the scene has {len(scene.media)}")
    pixels = camera.height * camera.width
    traced_samples = 0.0  # pixel samples, skipped pixels included: a pass's progress is its share of pixels

    def chunk_done(work: float) -> None:
        nonlocal traced_samples
        traced_samples += work
        if progress is not None:
            progress(first + traced_samples / pixels, samples)

    pacer = Pacer(chunk_done)
    start = time.perf_counter()
    while done < samples:
        end = min(samples, done + batch)
        render_samples(*args, cam, seed, done, end, 1, estimators, max_bounces, accum, pacer)
        done = end
    seconds = time.perf_counter() - start
    # seconds and paths count this call's work only
    traced = int(np.count_nonzero(estimators != SKIPPED))
    return RenderResult((accum / samples).astype(np.float32), seconds, (samples - first) * traced)
