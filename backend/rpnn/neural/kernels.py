"""The RPNN renderer's own tracing kernels: where along a camera ray it queries the
network, and the explicit bounces that carry a query further along the path."""

import math

from numba import njit, prange

from ..phase import phase_sample_direction, phase_sample_direction_from
from ..rng import next_uniform, seed_state
from ..tracing.forced import forced_collision
from ..tracing.image import spread_pixel
from ..tracing.integrator import (R2_ALPHA_1, R2_ALPHA_2, STREAM_BOUNCES, STREAM_FORCED_QUERIES, STREAM_PIXELS,
                                  STREAM_STRATA, camera_ray, sample_collision, scatter_vertex, spread_stride)
from ..tracing.pacing import Pacer


def camera_collisions(values, majorants, rows, suns, sky, cam, seed, sample, forced, hit, position, direction,
                      weight, pacer: Pacer | None = None) -> None:
    """Where the camera ray of sample index `sample` of every pixel scatters: the points
    where the RPNN renderer queries the network (hit, position, and the ray's direction).
    A delta-tracked pixel takes the first real collision, with render_samples' random
    streams, and weight 1; a `forced` pixel (one medium only) the forced first
    scattering's point (rpnn.tracing.forced) on a stream of its own, hit wherever a
    tentative point meets density, with weight sum(w), its estimate of the ray's
    collision probability. Either way weight x f(point), summed over hits, estimates
    the integral of sigma_t T f along the ray. Runs in chunks (rpnn.tracing.pacing)."""
    n = hit.shape[0] * hit.shape[1]
    (pacer or Pacer()).run(_camera_collisions_chunk, n, 1, values, majorants, rows, suns, sky, cam, seed, sample,
                           forced, hit, position, direction, weight, spread_stride(n))


@njit(cache=True, parallel=True)
def _camera_collisions_chunk(values, majorants, rows, suns, sky, cam, seed, sample, forced, hit, position, direction,
                             weight, stride, k0, k1):
    """camera_collisions for iterations k0..k1 of its spread pixel order."""
    height, width = hit.shape
    n = height * width
    for k in prange(k0, k1):
        pixel, px, py = spread_pixel(k, stride, n, width)
        if forced[py, px]:
            ox, oy, oz, dx, dy, dz, state = camera_ray(cam, seed, STREAM_FORCED_QUERIES, pixel, px, py, sample)
            total, t, _, state = forced_collision(values[0], majorants[0], rows[0], ox, oy, oz, dx, dy, dz, state)
            collided = total > 0.0
            weight[py, px] = total
        else:
            ox, oy, oz, dx, dy, dz, state = camera_ray(cam, seed, STREAM_PIXELS, pixel, px, py, sample)
            t, m, state = sample_collision(values, majorants, rows, ox, oy, oz, dx, dy, dz, math.inf, state)
            collided = m >= 0
            weight[py, px] = 1.0
        hit[py, px] = collided
        if collided:
            position[py, px, 0] = ox + t * dx
            position[py, px, 1] = oy + t * dy
            position[py, px, 2] = oz + t * dz
            direction[py, px, 0] = dx
            direction[py, px, 1] = dy
            direction[py, px, 2] = dz


def scatter_onward(values, majorants, rows, points, directions, phases, strata, bounces, seed, sample,
                   hit, position, direction, throughput, pacer: Pacer | None = None) -> None:
    """From points[i] (reached travelling along directions[i], phase row phases[i]),
    `bounces` phase-sampled, delta-tracked scatterings: hit[i] says whether all of
    them collided; position, direction are the last collision and the ray that reached
    it; throughput the product of the albedos at the new vertices. Sample index
    `sample` of point i has its own random stream, so calls per image sample are
    independent. The RPNN renderer queries the network there instead of at points[i].

    The first bounce's direction is stratified over the samples of a stratum (strata[i],
    the point's pixel): sample k takes the R2 lattice point k with a random shift per
    stratum (a Cranley-Patterson rotation), so each direction still follows the phase
    function exactly while a pixel's samples cover it evenly instead of clumping. Runs in
    chunks (rpnn.tracing.pacing)."""
    n = points.shape[0]
    (pacer or Pacer()).run(_scatter_onward_chunk, n, bounces, values, majorants, rows, points, directions, phases,
                           strata, bounces, seed, sample, hit, position, direction, throughput, spread_stride(n))


@njit(cache=True, parallel=True)
def _scatter_onward_chunk(values, majorants, rows, points, directions, phases, strata, bounces, seed, sample,
                          hit, position, direction, throughput, stride, k0, k1):
    """scatter_onward for iterations k0..k1 of its spread point order."""
    n = points.shape[0]
    for k in prange(k0, k1):
        i = k * stride % n
        state = seed_state(seed, STREAM_BOUNCES * 0x100000000 + i, sample)
        shift = seed_state(seed, STREAM_STRATA * 0x100000000 + strata[i], 0)
        shift_1, shift = next_uniform(shift)
        shift_2, shift = next_uniform(shift)
        x = points[i, 0]
        y = points[i, 1]
        z = points[i, 2]
        dx = directions[i, 0]
        dy = directions[i, 1]
        dz = directions[i, 2]
        phase = phases[i]
        tr_r = 1.0
        tr_g = 1.0
        tr_b = 1.0
        collided = True
        for bounce in range(bounces):
            if bounce == 0:
                dx, dy, dz, state = phase_sample_direction_from(phase, dx, dy, dz, (sample * R2_ALPHA_1 + shift_1) % 1.0,
                                                                (sample * R2_ALPHA_2 + shift_2) % 1.0, state)
            else:
                dx, dy, dz, state = phase_sample_direction(phase, dx, dy, dz, state)
            t, m, state = sample_collision(values, majorants, rows, x, y, z, dx, dy, dz, math.inf, state)
            if m < 0:
                collided = False
                break
            x, y, z, tr_r, tr_g, tr_b, phase = scatter_vertex(rows, m, t, x, y, z, dx, dy, dz, tr_r, tr_g, tr_b)
        hit[i] = collided
        if collided:
            position[i, 0] = x
            position[i, 1] = y
            position[i, 2] = z
            direction[i, 0] = dx
            direction[i, 1] = dy
            direction[i, 2] = dz
            throughput[i, 0] = tr_r
            throughput[i, 1] = tr_g
            throughput[i, 2] = tr_b
