"""Image samples: every pixel's camera rays, their radiance and coverage.

The path tracer's images and the RPNN renderer's path-traced orders come from here.
A pixel is traced either by delta tracking (`trace`, the path tracer's own estimator)
or, where `forced` marks it, with a forced first scattering (rpnn.tracing.forced:
the RPNN renderer's pixels that the cloud does not cover fully). Each has its own
random stream, so marking pixels never changes another pixel's samples.
"""

from numba import njit, prange

from .forced import forced_trace
from .integrator import STREAM_FORCED, STREAM_PIXELS, camera_ray, spread_stride, trace


@njit(cache=True, parallel=True)
def render_samples(values, majorants, rows, suns, sky, cam, seed, first_sample, last_sample, times, forced,
                   max_bounces, accum):
    """Add samples [first_sample x times, last_sample x times) of every pixel into
    accum (H, W, 4): RGB radiance and alpha = 1 - transmittance along the camera ray
    (delta tracked: one binary estimate per sample, did the camera ray collide; forced
    (forced[y, x], one medium only): the ratio-tracked transmittance). `times` > 1 traces
    several consecutive sample indices per pass (the RPNN renderer's path-traced samples
    per network sample); the caller divides by the count."""
    height, width, _ = accum.shape
    n = height * width
    stride = spread_stride(n)
    for k in prange(n):
        pixel = k * stride % n
        py = pixel // width
        px = pixel - py * width
        for s in range(first_sample * times, last_sample * times):
            if forced[py, px]:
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
