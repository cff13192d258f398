"""Forced first scattering: the camera ray's first scattering where a cloud barely
covers a pixel. Every ray that meets density scatters: ratio-tracked tentative points
weighted w_i = T_i sigma_t / rate, one kept with probability w_i / sum(w), the estimate
albedo x sum(w) x L_s(y). Unbiased by Campbell's theorem; one medium only. Derivation
and measurements: docs/rpnn.md, "Forced first scattering".
"""

import math

from numba import njit

from ..environment import environment_has_map, environment_is_black, environment_radiance
from ..phase import PHASE_PARAMS, phase_eval, phase_sample_direction
from ..volume.grid import ALBEDO_START, PHASE_START
from .integrator import direct_environment, direct_sun, trace_from
from .medium import majorant_depth, ratio_tracked_collision

# The fewest tentative points per ray: each costs one density lookup where a shadow
# ray costs tens, and 16 estimate a thin ray's optical depth to a few percent.
CANDIDATES = 16


@njit(cache=True)
def forced_collision(values, majorant, row, ox, oy, oz, dx, dy, dz, state):
    """The forced first scattering's point on the ray from o toward d through one
    medium: (sum(w), distance of the kept point, the walk's transmittance estimate,
    state); sum(w) = 0 where no tentative point meets density (no point kept, distance
    inf)."""
    depth = majorant_depth(values, majorant, row, ox, oy, oz, dx, dy, dz)
    if depth <= 0.0:
        return 0.0, math.inf, 1.0, state
    return ratio_tracked_collision(values, majorant, row, ox, oy, oz, dx, dy, dz, max(1.0, CANDIDATES / depth), state)


@njit(cache=True)
def forced_trace(values, majorants, rows, suns, sky, ox, oy, oz, dx, dy, dz, max_bounces, state):
    """Radiance along the camera ray from o toward d, scattering orders 1..max_bounces + 1
    and the sky as `trace` counts them, with a forced first scattering in medium 0:
    (r, g, b, 1 - the ratio-tracked transmittance, state)."""
    row = rows[0]
    r = 0.0
    g = 0.0
    b = 0.0
    total, t, through, state = forced_collision(values[0], majorants[0], row, ox, oy, oz, dx, dy, dz, state)
    if total > 0.0:
        x = ox + t * dx
        y = oy + t * dy
        z = oz + t * dz
        phase = row[PHASE_START:PHASE_START + PHASE_PARAMS]
        if suns.shape[0] > 0:
            sr, sg, sb, state = direct_sun(values, majorants, rows, suns, phase, x, y, z, dx, dy, dz, state)
            r += sr
            g += sg
            b += sb
        has_map = environment_has_map(sky) and not environment_is_black(sky)
        if has_map:
            er, eg, eb, state = direct_environment(values, majorants, rows, sky, phase, x, y, z, dx, dy, dz, state)
            r += er
            g += eg
            b += eb
        if max_bounces > 0 or not environment_is_black(sky):
            ex, ey, ez, state = phase_sample_direction(phase, dx, dy, dz, state)
            phase_pdf = phase_eval(phase, ex * dx + ey * dy + ez * dz) if has_map else 0.0
            lr, lg, lb, _, state = trace_from(values, majorants, rows, suns, sky, x, y, z, ex, ey, ez, 1, max_bounces,
                                              phase_pdf, state)
            r += lr
            g += lg
            b += lb
        r *= total * row[ALBEDO_START]
        g *= total * row[ALBEDO_START + 1]
        b *= total * row[ALBEDO_START + 2]
    sr, sg, sb = environment_radiance(sky, dx, dy, dz)
    return r + through * sr, g + through * sg, b + through * sb, 1.0 - through, state
