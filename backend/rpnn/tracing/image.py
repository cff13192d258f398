"""Image samples: every pixel's camera rays, their radiance and coverage, and the
points along them where the RPNN renderer queries its network.

The path tracer's images and the RPNN renderer's path-traced orders come from here.
Each pixel has an estimator code: DELTA_TRACKED (`trace`, the path tracer's own
estimator), FORCED, a forced first scattering (rpnn.tracing.forced: the pixels that
the cloud does not cover fully, in the RPNN renderer and in `rpnn bench rpnn`'s
references), or SKIPPED (not traced). Each pixel and estimator has its own random
stream, so choosing one pixel's estimator never changes another pixel's samples: an
image traced with several codes equals, pixel by pixel, the images traced with one
code each.
"""


from numba import njit, prange

from .forced import forced_trace
from .integrator import STREAM_FORCED, STREAM_PIXELS, camera_ray, spread_stride, trace
from .pacing import Pacer

# Estimator codes of render_samples' pixels (int8).
DELTA_TRACKED = 0
FORCED = 1
SKIPPED = 2


@njit(cache=True, inline="always")
def spread_pixel(k, stride, n, width):
    """Iteration k of a parallel loop over n pixels in spread order (spread_stride, so
    that each thread gets pixels from the whole frame): (flat index, x, y)."""
    pixel = k * stride % n
    py = pixel // width
    return pixel, pixel - py * width, py


def render_samples(values, majorants, rows, suns, sky, cam, seed, first_sample, last_sample, times, estimators,
                   max_bounces, accum, pacer: Pacer | None = None) -> None:
    """Add samples [first_sample x times, last_sample x times) of every pixel into
    accum (H, W, 4): RGB radiance and alpha = 1 - transmittance along the camera ray,
    by the pixel's estimator (estimators[y, x]): DELTA_TRACKED, one binary estimate per
    sample, did the camera ray collide; FORCED (one medium only), the ratio-tracked
    transmittance; SKIPPED pixels are left as they are. `times` > 1 traces
    several consecutive sample indices per pass (the RPNN renderer's path-traced samples
    per network sample); the caller divides by the count. Runs in chunks of pixels
    (rpnn.tracing.pacing), `pacer`'s or a fresh one's."""
    n = accum.shape[0] * accum.shape[1]
    (pacer or Pacer()).run(_render_samples_chunk, n, (last_sample - first_sample) * times, values, majorants, rows,
                           suns, sky, cam, seed, first_sample, last_sample, times, estimators, max_bounces, accum,
                           spread_stride(n))


@njit(cache=True, parallel=True)
def _render_samples_chunk(values, majorants, rows, suns, sky, cam, seed, first_sample, last_sample, times,
                          estimators, max_bounces, accum, stride, k0, k1):
    """render_samples for iterations k0..k1 of its spread pixel order."""
    height, width, _ = accum.shape
    n = height * width
    for k in prange(k0, k1):
        pixel, px, py = spread_pixel(k, stride, n, width)
        estimator = estimators[py, px]
        if estimator == SKIPPED:
            continue
        for s in range(first_sample * times, last_sample * times):
            if estimator == FORCED:
                ox, oy, oz, dx, dy, dz, state = camera_ray(cam, seed, STREAM_FORCED, pixel, px, py, s)
                r, g, b, alpha, state = forced_trace(values, majorants, rows, suns, sky, ox, oy, oz, dx, dy, dz,
                                                     max_bounces, state)
            else:
                ox, oy, oz, dx, dy, dz, state = camera_ray(cam, seed, STREAM_PIXELS, pixel, px, py, s)
                r, g, b, hit, state = trace(values, majorants, rows, suns, sky, ox, oy, oz, dx, dy, dz, 0,
                                            max_bounces, state)
                alpha = 1.0 if hit else 0.0
            accum[py, px, 0] += r
            accum[py, px, 1] += g
            accum[py, px, 2] += b
            accum[py, px, 3] += alpha
