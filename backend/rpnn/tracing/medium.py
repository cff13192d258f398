"""Tracking in one heterogeneous medium against its majorant grid.

Rays are given in world space with a unit direction, so the ray parameter t is a
world distance everywhere. The ray is mapped into array coordinates (see
rpnn.volume.grid) and cut into segments by the majorant cells it crosses
(`majorant_segments`, after pbrt-v4's majorant iterator); inside a segment the
exponential free-flight sample uses the segment's majorant and restarts at its end,
which is exact because the exponential distribution is memoryless.

- `sample_free_flight`: delta tracking; returns the first real collision distance,
  distributed with density sigma_t(t) T(t), or inf.
- `transmittance`: ratio tracking with unbiased Russian roulette on small values;
  an unbiased estimate of T(0, t_max).
- `majorant_depth`: the majorant's optical depth along a ray;
  `ratio_tracked_collision`: a collision estimate from every tentative point of
  ratio tracking (rpnn.tracing.forced).

Every tracker stops after MAX_TRACKING_STEPS tentative points on one ray and treats
the rest of the ray as opaque, so a ray always ends (bias: docs/path-tracer.md,
"Tracking step cap").
"""

import math

from numba import njit

from ..rng import next_uniform
from ..volume.grid import CELL, EXTINCTION

_ROULETTE_BELOW = 0.1
_ROULETTE_SURVIVAL = 0.5
# Tentative points one tracker draws on one ray at most. The volume check
# (rpnn.volume.grid.check_optical_thickness) keeps a ray's majorant depth, the mean
# number of points, far below it.
MAX_TRACKING_STEPS = 1 << 20


@njit(cache=True, inline="always")
def density_at(values, qx, qy, qz):
    """Trilinear density at array coordinates q (voxel centres at integers), zero
    outside the grid."""
    nx, ny, nz = values.shape
    fx = math.floor(qx)
    fy = math.floor(qy)
    fz = math.floor(qz)
    ix = int(fx)
    iy = int(fy)
    iz = int(fz)
    # No corner inside first: half of a descriptor's lookups end here (docs/rpnn.md, "Process settings").
    if ix < -1 or iy < -1 or iz < -1 or ix >= nx or iy >= ny or iz >= nz:
        return 0.0
    tx = qx - fx
    ty = qy - fy
    tz = qz - fz
    if ix >= 0 and iy >= 0 and iz >= 0 and ix + 1 < nx and iy + 1 < ny and iz + 1 < nz:
        c00 = values[ix, iy, iz] * (1.0 - tz) + values[ix, iy, iz + 1] * tz
        c01 = values[ix, iy + 1, iz] * (1.0 - tz) + values[ix, iy + 1, iz + 1] * tz
        c10 = values[ix + 1, iy, iz] * (1.0 - tz) + values[ix + 1, iy, iz + 1] * tz
        c11 = values[ix + 1, iy + 1, iz] * (1.0 - tz) + values[ix + 1, iy + 1, iz + 1] * tz
        return ((c00 * (1.0 - ty) + c01 * ty) * (1.0 - tx) + (c10 * (1.0 - ty) + c11 * ty) * tx)
    total = 0.0
    for corner in range(8):
        i = ix + (corner >> 2)
        j = iy + ((corner >> 1) & 1)
        k = iz + (corner & 1)
        if 0 <= i < nx and 0 <= j < ny and 0 <= k < nz:
            w = (tx if corner >> 2 else 1.0 - tx) * (ty if (corner >> 1) & 1 else 1.0 - ty) * \
                (tz if corner & 1 else 1.0 - tz)
            total += w * values[i, j, k]
    return total


@njit(cache=True, inline="always")
def to_array_space(row, x, y, z):
    return (row[0] * x + row[1] * y + row[2] * z + row[3],
            row[4] * x + row[5] * y + row[6] * z + row[7],
            row[8] * x + row[9] * y + row[10] * z + row[11])


@njit(cache=True, inline="always")
def to_array_direction(row, x, y, z):
    return (row[0] * x + row[1] * y + row[2] * z,
            row[4] * x + row[5] * y + row[6] * z,
            row[8] * x + row[9] * y + row[10] * z)


@njit(cache=True, inline="always")
def _slab(o, d, lo, hi):
    if d == 0.0:
        if lo < o < hi:
            return -math.inf, math.inf
        return math.inf, -math.inf
    inv = 1.0 / d
    t0 = (lo - o) * inv
    t1 = (hi - o) * inv
    if t0 > t1:
        return t1, t0
    return t0, t1


@njit(cache=True, inline="always")
def majorant_segments(values, majorant, row, ox, oy, oz, dx, dy, dz, t_max):
    """The ray's majorant iterator: a 3D DDA over the majorant cells, from where the ray
    enters the grid's box (one voxel wider than the voxel centres) to min(t_max, its
    exit). Returns the ray in array coordinates (origin, direction) for density lookups
    and the iterator state that `next_segment` advances."""
    cell = row[CELL]
    qox, qoy, qoz = to_array_space(row, ox, oy, oz)
    qdx, qdy, qdz = to_array_direction(row, dx, dy, dz)
    nx, ny, nz = values.shape
    a0, a1 = _slab(qox, qdx, -1.0, nx)
    b0, b1 = _slab(qoy, qdy, -1.0, ny)
    c0, c1 = _slab(qoz, qdz, -1.0, nz)
    t = max(0.0, a0, b0, c0)
    t_end = min(t_max, a1, b1, c1)
    mx, my, mz = majorant.shape
    # Majorant-cell coordinates m = (q + 1) / cell.
    mox = (qox + 1.0) / cell
    moy = (qoy + 1.0) / cell
    moz = (qoz + 1.0) / cell
    mdx = qdx / cell
    mdy = qdy / cell
    mdz = qdz / cell
    cx = min(max(int(math.floor(mox + t * mdx)), 0), mx - 1)
    cy = min(max(int(math.floor(moy + t * mdy)), 0), my - 1)
    cz = min(max(int(math.floor(moz + t * mdz)), 0), mz - 1)
    step_x = 1 if mdx > 0.0 else -1
    step_y = 1 if mdy > 0.0 else -1
    step_z = 1 if mdz > 0.0 else -1
    delta_x = abs(1.0 / mdx) if mdx != 0.0 else math.inf
    delta_y = abs(1.0 / mdy) if mdy != 0.0 else math.inf
    delta_z = abs(1.0 / mdz) if mdz != 0.0 else math.inf
    next_x = ((cx + (1 if mdx > 0.0 else 0)) - mox) / mdx if mdx != 0.0 else math.inf
    next_y = ((cy + (1 if mdy > 0.0 else 0)) - moy) / mdy if mdy != 0.0 else math.inf
    next_z = ((cz + (1 if mdz > 0.0 else 0)) - moz) / mdz if mdz != 0.0 else math.inf
    return (qox, qoy, qoz, qdx, qdy, qdz,
            (t, t_end, cx, cy, cz, step_x, step_y, step_z, delta_x, delta_y, delta_z, next_x, next_y, next_z, False))


@njit(cache=True, inline="always")
def next_segment(majorant, sigma_scale, segments):
    """The next segment of the ray: (more, t0, t1, majorant extinction over [t0, t1),
    the iterator after it); more is False once the ray has left the grid or reached
    t_max."""
    (t, t_end, cx, cy, cz, step_x, step_y, step_z, delta_x, delta_y, delta_z, next_x, next_y, next_z,
     pending) = segments
    if pending:  # step out of the last segment's cell first (lazily, as pbrt's iterator does)
        mx, my, mz = majorant.shape
        if next_x <= next_y and next_x <= next_z:
            cx += step_x
            next_x += delta_x
            inside = 0 <= cx < mx
        elif next_y <= next_z:
            cy += step_y
            next_y += delta_y
            inside = 0 <= cy < my
        else:
            cz += step_z
            next_z += delta_z
            inside = 0 <= cz < mz
        if not inside:
            t = t_end
    if t >= t_end:
        return False, t, t, 0.0, segments
    t_exit = min(next_x, next_y, next_z, t_end)
    return (True, t, t_exit, majorant[cx, cy, cz] * sigma_scale,
            (t_exit, t_end, cx, cy, cz, step_x, step_y, step_z, delta_x, delta_y, delta_z, next_x, next_y, next_z,
             True))


@njit(cache=True)
def _walk(values, majorant, row, ox, oy, oz, dx, dy, dz, t_max, state, ratio):
    """Delta tracking (ratio=False): (t_hit or inf, 1, state, steps). Ratio tracking up
    to t_max (ratio=True): (inf, T estimate, state, steps). steps counts the tentative
    points; past MAX_TRACKING_STEPS the ray ends as if opaque there."""
    sigma_scale = row[EXTINCTION]
    qox, qoy, qoz, qdx, qdy, qdz, segments = majorant_segments(values, majorant, row, ox, oy, oz, dx, dy, dz, t_max)
    tr = 1.0
    steps = 0
    while True:
        more, t, t_exit, mu, segments = next_segment(majorant, sigma_scale, segments)
        if not more:
            break
        if mu > 0.0:
            while True:
                u, state = next_uniform(state)
                t -= math.log(1.0 - u) / mu
                if t >= t_exit:
                    break
                steps += 1
                if steps > MAX_TRACKING_STEPS:
                    if ratio:
                        return math.inf, 0.0, state, steps
                    return t, tr, state, steps
                sigma = density_at(values, qox + t * qdx, qoy + t * qdy, qoz + t * qdz) * sigma_scale
                if ratio:
                    tr *= 1.0 - sigma / mu
                    if tr < _ROULETTE_BELOW:
                        u, state = next_uniform(state)
                        if u >= _ROULETTE_SURVIVAL:
                            return math.inf, 0.0, state, steps
                        tr /= _ROULETTE_SURVIVAL
                else:
                    u, state = next_uniform(state)
                    if u * mu < sigma:
                        return t, tr, state, steps
    return math.inf, tr, state, steps


@njit(cache=True)
def majorant_depth(values, majorant, row, ox, oy, oz, dx, dy, dz):
    """The majorant's optical depth along the whole ray (the integral of the majorant
    extinction): the mean number of tentative collisions a tracker draws on it."""
    sigma_scale = row[EXTINCTION]
    _, _, _, _, _, _, segments = majorant_segments(values, majorant, row, ox, oy, oz, dx, dy, dz, math.inf)
    depth = 0.0
    while True:
        more, t0, t1, mu, segments = next_segment(majorant, sigma_scale, segments)
        if not more:
            break
        depth += mu * (t1 - t0)
    return depth


@njit(cache=True)
def _reservoir_walk(values, majorant, row, ox, oy, oz, dx, dy, dz, rate_scale, state):
    """ratio_tracked_collision, and the count of its tentative points (past
    MAX_TRACKING_STEPS the ray ends as if opaque there)."""
    sigma_scale = row[EXTINCTION]
    qox, qoy, qoz, qdx, qdy, qdz, segments = majorant_segments(values, majorant, row, ox, oy, oz, dx, dy, dz,
                                                               math.inf)
    tr = 1.0
    total = 0.0
    chosen = math.inf
    steps = 0
    while True:
        more, t, t_exit, mu, segments = next_segment(majorant, sigma_scale, segments)
        if not more:
            break
        rate = mu * rate_scale
        if rate > 0.0:
            while True:
                u, state = next_uniform(state)
                t -= math.log(1.0 - u) / rate
                if t >= t_exit:
                    break
                steps += 1
                if steps > MAX_TRACKING_STEPS:
                    return total, chosen, 0.0, state, steps
                ratio = density_at(values, qox + t * qdx, qoy + t * qdy, qoz + t * qdz) * sigma_scale / rate
                if ratio > 0.0:
                    w = tr * ratio
                    total += w
                    u, state = next_uniform(state)
                    if u * total < w:  # reservoir: each point kept with probability w_i / sum
                        chosen = t
                    tr *= 1.0 - ratio
                    if tr < _ROULETTE_BELOW:
                        u, state = next_uniform(state)
                        if u >= _ROULETTE_SURVIVAL:
                            return total, chosen, 0.0, state, steps
                        tr /= _ROULETTE_SURVIVAL
    return total, chosen, tr, state, steps


@njit(cache=True)
def ratio_tracked_collision(values, majorant, row, ox, oy, oz, dx, dy, dz, rate_scale, state):
    """A collision estimate along the whole ray by ratio tracking: tentative points at
    rate_scale x the majorant (rate lambda >= sigma_t), each weighted w_i = T_i sigma_t /
    lambda, T_i the ratio-tracking estimate of the transmittance up to it. Returns
    (sum of w_i, distance of one point chosen with probability w_i / sum, estimate of
    T(0, inf), state). For any f, E[sum_i w_i f(t_i)] = integral of sigma_t(t) T(0, t)
    f(t) dt (Campbell's theorem, and each T_i is unbiased given the point), so sum x
    f(chosen) estimates that integral; sum itself estimates 1 - T(0, inf)."""
    total, chosen, tr, state, _ = _reservoir_walk(values, majorant, row, ox, oy, oz, dx, dy, dz, rate_scale, state)
    return total, chosen, tr, state


@njit(cache=True)
def tracking_steps(values, majorant, row, ox, oy, oz, dx, dy, dz, t_max, state, ratio):
    """The tentative points delta (ratio=False) or ratio tracking draws on the ray, and
    the state after it: a step count above MAX_TRACKING_STEPS means the cap ended it."""
    _, _, state, steps = _walk(values, majorant, row, ox, oy, oz, dx, dy, dz, t_max, state, ratio)
    return steps, state


@njit(cache=True)
def sample_free_flight(values, majorant, row, ox, oy, oz, dx, dy, dz, t_max, state):
    """Distance to the first real collision before t_max (inf if none)."""
    t, _, state, _ = _walk(values, majorant, row, ox, oy, oz, dx, dy, dz, t_max, state, False)
    return t, state


@njit(cache=True)
def transmittance(values, majorant, row, ox, oy, oz, dx, dy, dz, t_max, state):
    """Unbiased estimate of exp(-integral of sigma_t over [0, t_max])."""
    _, tr, state, _ = _walk(values, majorant, row, ox, oy, oz, dx, dy, dz, t_max, state, True)
    return tr, state
