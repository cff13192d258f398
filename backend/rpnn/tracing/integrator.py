"""The volumetric path integrator, shared by every image and every training sample.

Estimator (unbiased up to the max-bounce cutoff, which Cycles shares):
- camera ray -> delta-tracked collision against all media (the earliest real
  collision of independent per-medium trackers, which is exact: the transmittances
  multiply);
- at each collision: throughput *= albedo; next-event estimation to every sun
  (direction uniform over the sun's disc, ratio-tracked shadow transmittance,
  phase function); with an environment map, one next-event sample of the map
  (rpnn.environment) weighted by the power heuristic against phase sampling; then a
  phase-sampled continuation;
- an escaping ray adds throughput x sky radiance (from a map: times the power
  heuristic's other weight where the vertex before it sampled the map);
- Russian roulette on the throughput, survival min(1, max channel), no cap;
- scatter vertices 0..max_bounces are shaded (direct sun and sky), a collision
  beyond that ends the path: max_bounces = 0 is single scattering, as in Cycles.

`inscattered_samples` is the estimator the RPNN learns: L_i(x, w), the radiance
scattered at x toward -w (w = direction of the ray that reached x) with the
uncollided sunlight at x removed: the path after x, without next-event estimation
at x itself. The full estimate at a collision is albedo * (direct sun + L_i).
"""

import math

from numba import njit, prange

from ..camera import generate_ray
from ..environment import (environment_has_map, environment_is_black, environment_pdf, environment_radiance,
                           power_heuristic, sample_environment)
from ..lights import sample_sun_direction
from ..phase import phase_eval, phase_sample_direction
from ..rng import next_uniform, seed_state
from ..phase import PHASE_PARAMS
from ..volume.grid import ALBEDO_START, PHASE_START
from .medium import sample_free_flight, transmittance
from .pacing import Pacer

# Random streams: separate seeds for image pixels, for L_i query points, for the
# RPNN renderer's explicit bounces, for the shifts of its stratified first bounce and for
# its forced first scatterings in thin pixels (rpnn.tracing.forced), path-traced and
# network queries apart.
STREAM_PIXELS = 0
STREAM_INSCATTER = 1
STREAM_BOUNCES = 2
STREAM_STRATA = 3
STREAM_FORCED = 4
STREAM_FORCED_QUERIES = 5
# rpnn datagen's rays toward training points: the attempt is the path index within one
# stream argument, 7 (the shipped training data's; numerically pixel 7 of STREAM_PIXELS,
# which datagen never draws).
STREAM_TRAINING_RAYS = 7
# The RPNN renderer's per-pixel shifts of its stratified sky directions (rpnn.neural.renderer).
STREAM_SKY_QUERIES = 8
# The R2 rank-1 lattice (Roberts 2018): sample k of a stratum sits at frac(k * ALPHA +
# shift), which spreads any number of consecutive samples evenly over [0, 1)^2.
_PLASTIC = 1.324717957244746
R2_ALPHA_1 = 1.0 / _PLASTIC
R2_ALPHA_2 = 1.0 / (_PLASTIC * _PLASTIC)
# Load balance: numba splits a prange statically into contiguous blocks and a path's
# cost depends on where it goes, so the kernels visit their pixels or points in a spread
# order (`spread_stride`), which makes any contiguous block (a thread's share, a chunk)
# a sample of the whole image (docs/rpnn.md, "load balance").


@njit(cache=True)
def spread_stride(n):
    """A stride coprime to n near n / golden ratio: iteration k visits item k * stride % n,
    which visits every item once and spreads any run of consecutive k over all of them."""
    stride = max(1, int(n * 0.6180339887498949))
    while math.gcd(stride, n) != 1:
        stride += 1
    return stride


@njit(cache=True, inline="always")
def camera_ray(cam, seed, stream, pixel, px, py, sample):
    """The camera ray of sample index `sample` of pixel (px, py) (flat index `pixel`) in a
    random stream, and the stream's state after it: (ox, oy, oz, dx, dy, dz, state)."""
    state = seed_state(seed, stream * 0x100000000 + pixel, sample)
    u, state = next_uniform(state)
    v, state = next_uniform(state)
    ox, oy, oz, dx, dy, dz = generate_ray(cam, px, py, u, v)
    return ox, oy, oz, dx, dy, dz, state


@njit(cache=True)
def sample_collision(values, majorants, rows, ox, oy, oz, dx, dy, dz, t_max, state):
    """(distance, medium index or -1, state) of the first real collision."""
    best = t_max
    hit = -1
    for m in range(len(values)):
        t, state = sample_free_flight(values[m], majorants[m], rows[m], ox, oy, oz, dx, dy, dz, best, state)
        if t < best:
            best = t
            hit = m
    return best, hit, state


@njit(cache=True)
def total_transmittance(values, majorants, rows, ox, oy, oz, dx, dy, dz, t_max, state):
    tr = 1.0
    for m in range(len(values)):
        t_m, state = transmittance(values[m], majorants[m], rows[m], ox, oy, oz, dx, dy, dz, t_max, state)
        tr *= t_m
        if tr == 0.0:
            break
    return tr, state


@njit(cache=True)
def direct_sun(values, majorants, rows, suns, phase, x, y, z, dx, dy, dz, state):
    """Sum over suns of irradiance x phase x transmittance toward the sun."""
    r = 0.0
    g = 0.0
    b = 0.0
    for s in range(suns.shape[0]):
        lx, ly, lz, state = sample_sun_direction(suns[s], state)
        p = phase_eval(phase, lx * dx + ly * dy + lz * dz)
        tr, state = total_transmittance(values, majorants, rows, x, y, z, lx, ly, lz, math.inf, state)
        w = p * tr
        r += w * suns[s, 3]
        g += w * suns[s, 4]
        b += w * suns[s, 5]
    return r, g, b, state


@njit(cache=True)
def direct_environment(values, majorants, rows, env, phase, x, y, z, dx, dy, dz, state):
    """One map-sampled direction's radiance x phase x transmittance / pdf, MIS-weighted
    (power heuristic) against phase sampling; the escape in `trace_from` takes the
    complementary weight."""
    lx, ly, lz, pdf, er, eg, eb, state = sample_environment(env, state)
    if pdf <= 0.0 or er + eg + eb <= 0.0:
        return 0.0, 0.0, 0.0, state
    p = phase_eval(phase, lx * dx + ly * dy + lz * dz)
    if p <= 0.0:
        return 0.0, 0.0, 0.0, state
    tr, state = total_transmittance(values, majorants, rows, x, y, z, lx, ly, lz, math.inf, state)
    w = tr * p * power_heuristic(pdf, p) / pdf
    return w * er, w * eg, w * eb, state


@njit(cache=True, inline="always")
def scatter_vertex(rows, m, t, ox, oy, oz, dx, dy, dz, tr_r, tr_g, tr_b):
    """Move to the collision t along the ray with medium m: the new position, the
    throughput times that medium's albedo, and its phase parameter row."""
    row = rows[m]
    return (ox + t * dx, oy + t * dy, oz + t * dz, tr_r * row[ALBEDO_START], tr_g * row[ALBEDO_START + 1],
            tr_b * row[ALBEDO_START + 2], row[PHASE_START:PHASE_START + PHASE_PARAMS])


@njit(cache=True)
def trace(values, majorants, rows, suns, sky, ox, oy, oz, dx, dy, dz, depth, max_bounces, state):
    """Radiance arriving at o from direction -d (propagating along -d), given that
    `depth` scatter vertices precede this ray and none sampled the sky map at o.
    Returns (r, g, b, first segment collided, state)."""
    return trace_from(values, majorants, rows, suns, sky, ox, oy, oz, dx, dy, dz, depth, max_bounces, 0.0, state)


@njit(cache=True)
def trace_from(values, majorants, rows, suns, sky, ox, oy, oz, dx, dy, dz, depth, max_bounces, phase_pdf, state):
    """As `trace`; `phase_pdf` > 0: o is a scatter vertex that sampled the sky map and d
    was phase-sampled there with this density, so an escape along d takes the MIS weight;
    `phase_pdf` < 0: an escape along d is not counted (the sky's uncollided light at o)."""
    tr_r = 1.0
    tr_g = 1.0
    tr_b = 1.0
    r = 0.0
    g = 0.0
    b = 0.0
    collided_first = False
    first = True
    has_map = environment_has_map(sky)
    black = environment_is_black(sky)
    skip_first_escape = phase_pdf < 0.0
    while True:
        t, m, state = sample_collision(values, majorants, rows, ox, oy, oz, dx, dy, dz, math.inf, state)
        if m < 0:
            if not black and not (first and skip_first_escape):
                er, eg, eb = environment_radiance(sky, dx, dy, dz)
                w = 1.0
                if phase_pdf > 0.0:
                    w = power_heuristic(phase_pdf, environment_pdf(sky, dx, dy, dz))
                r += w * tr_r * er
                g += w * tr_g * eg
                b += w * tr_b * eb
            break
        if first:
            collided_first = True
            first = False
        if depth > max_bounces:
            break
        ox, oy, oz, tr_r, tr_g, tr_b, phase = scatter_vertex(rows, m, t, ox, oy, oz, dx, dy, dz, tr_r, tr_g, tr_b)
        if suns.shape[0] > 0:
            sr, sg, sb, state = direct_sun(values, majorants, rows, suns, phase, ox, oy, oz, dx, dy, dz, state)
            r += tr_r * sr
            g += tr_g * sg
            b += tr_b * sb
        if has_map and not black:
            er, eg, eb, state = direct_environment(values, majorants, rows, sky, phase, ox, oy, oz, dx, dy, dz, state)
            r += tr_r * er
            g += tr_g * eg
            b += tr_b * eb
        if depth == max_bounces and black:
            break  # the next collision would be dropped and an escape adds nothing
        survive = min(1.0, max(tr_r, tr_g, tr_b))
        if survive <= 0.0:
            break
        if survive < 1.0:
            u, state = next_uniform(state)
            if u >= survive:
                break
            tr_r /= survive
            tr_g /= survive
            tr_b /= survive
        nx, ny, nz, state = phase_sample_direction(phase, dx, dy, dz, state)
        phase_pdf = phase_eval(phase, nx * dx + ny * dy + nz * dz) if has_map else 0.0
        dx, dy, dz = nx, ny, nz
        depth += 1
    return r, g, b, collided_first, state


def inscattered_samples(values, majorants, rows, point_suns, sky, points, directions, phases, counts,
                        seed, first_sample, max_bounces, sums, sums_sq, pacer: Pacer | None = None,
                        direct_sky: bool = True) -> None:
    """For point i, add `counts[i]` samples of L_i(points[i], directions[i]) (sample
    indices first_sample[i] onward) into sums[i] and their squares into sums_sq[i].
    `phases[i]` is the phase parameter row at the point and `point_suns[i]` (S, 7)
    the suns lighting it (training data gives every point its own light).
    `direct_sky` False leaves out the sky's uncollided light at the point too (the
    RPNN renderer path-traces it apart). Runs in chunks (rpnn.tracing.pacing)."""
    n = points.shape[0]
    work = max(1.0, float(counts.mean())) if n else 1.0
    (pacer or Pacer()).run(_inscattered_samples_chunk, n, work, values, majorants, rows, point_suns, sky, points,
                           directions, phases, counts, seed, first_sample, max_bounces, sums, sums_sq,
                           0.0 if direct_sky else -1.0, spread_stride(n))


@njit(cache=True, parallel=True)
def _inscattered_samples_chunk(values, majorants, rows, point_suns, sky, points, directions, phases, counts,
                               seed, first_sample, max_bounces, sums, sums_sq, first_escape, stride, k0, k1):
    """inscattered_samples for iterations k0..k1 of its spread point order (first_escape:
    trace_from's phase_pdf, 0 to count the first segment's escape, -1 not to)."""
    n = points.shape[0]
    for k in prange(k0, k1):
        i = k * stride % n
        suns = point_suns[i]
        x = points[i, 0]
        y = points[i, 1]
        z = points[i, 2]
        for s in range(first_sample[i], first_sample[i] + counts[i]):
            state = seed_state(seed, STREAM_INSCATTER * 0x100000000 + i, s)
            dx, dy, dz, state = phase_sample_direction(phases[i], directions[i, 0], directions[i, 1],
                                                       directions[i, 2], state)
            r, g, b, _, state = trace_from(values, majorants, rows, suns, sky, x, y, z, dx, dy, dz, 1,
                                           max_bounces, first_escape, state)
            sums[i, 0] += r
            sums[i, 1] += g
            sums[i, 2] += b
            sums_sq[i, 0] += r * r
            sums_sq[i, 1] += g * g
            sums_sq[i, 2] += b * b
