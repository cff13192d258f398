"""Phase functions: Henyey-Greenstein and Cycles' Mie fit (a mixture of two Draine lobes),
evaluation and exact sampling (docs/path-tracer.md, "Phase functions").
"""

import math

import numpy as np
from numba import njit

from .frame import direction_around
from .rng import next_uniform

INV_4PI = 1.0 / (4.0 * math.pi)

# Layout of a phase parameter row: (g1, g2, alpha, w).
PHASE_PARAMS = 4


def henyey_greenstein(g: float) -> np.ndarray:
    """Parameters of a Henyey-Greenstein phase function with mean cosine g."""
    return np.array([_clamp_g(g), 0.0, 0.0, 0.0])


def mie_fit(diameter_um: float) -> np.ndarray:
    """Parameters of Cycles' Mie approximation for droplet diameter in micrometres.

    The piecewise fit of Jendersie & d'Eon 2023 exactly as Cycles 5.0 evaluates it
    (kernel/closure/volume_util.h: diameter clamped below at 0, no upper clamp).
    """
    d = max(float(diameter_um), 0.0)
    if d <= 0.1:
        g_hg = 13.8 * d * d
        g_d = 1.1456 * d * math.sin(9.29044 * d)
        alpha = 250.0
        w_d = 0.252977 - 312.983 * d ** 4.3
    elif d < 1.5:
        log_d = math.log(d)
        a = (log_d - 0.238604) * (log_d + 1.00667)
        b = 0.507522 - 0.15677 * log_d
        c = 1.19692 * math.cos(a / b) + 1.37932 * log_d + 0.0625835
        g_hg = 0.862 - 0.143 * log_d * log_d
        g_d = 0.379685 * math.cos(c) + 0.344213
        alpha = 250.0
        w_d = 0.146209 * math.cos(3.38707 * log_d + 2.11193) + 0.316072 + 0.0778917 * log_d
    elif d < 5.0:
        log_d = math.log(d)
        g_hg = 0.0604931 * math.log(log_d) + 0.940256
        g_d = 0.500411 - 0.081287 / (-2.0 * log_d + math.tan(log_d) + 1.27551)
        alpha = 7.30354 * log_d + 6.31675
        w_d = 0.026914 * (log_d - math.cos(5.68947 * (math.log(log_d) - 0.0292149))) + 0.3764
    else:
        g_hg = math.exp(-0.0990567 / (d - 1.67154))
        g_d = math.exp(-2.20679 / (d + 3.91029) - 0.428934)
        alpha = math.exp(3.62489 - 8.29288 / (d + 5.52825))
        w_d = math.exp(-0.599085 / (d - 0.641583) - 0.665888)
    return np.array([_clamp_g(g_hg), _clamp_g(g_d), alpha, w_d])


def mean_cosine(params: np.ndarray) -> float:
    """The mean scattering cosine of a parameter row: g for Henyey-Greenstein; for the
    Draine mixture (1 - w) g1 + w g2 (1 + alpha (3 + 2 g2^2) / 5) / (1 + alpha (1 + 2 g2^2) / 3)
    (Draine 2003, eq. 5)."""
    g1, g2, alpha, w = (float(v) for v in params)
    draine = g2 * (1.0 + alpha * (3.0 + 2.0 * g2 * g2) / 5.0) / (1.0 + alpha * (1.0 + 2.0 * g2 * g2) / 3.0)
    return (1.0 - w) * g1 + w * draine


def _clamp_g(g: float) -> float:
    """Cycles clamps |g| to 1 - 1e-3 for both lobes."""
    return math.copysign(min(abs(g), 1.0 - 1e-3), g)


@njit(cache=True, inline="always")
def _draine(mu, g, alpha):
    denom = 1.0 + g * g - 2.0 * g * mu
    hg = (1.0 - g * g) / (denom * math.sqrt(denom)) * INV_4PI
    if alpha == 0.0:
        return hg
    return hg * (1.0 + alpha * mu * mu) / (1.0 + alpha * (1.0 + 2.0 * g * g) / 3.0)


@njit(cache=True)
def phase_eval(params, mu):
    """p(mu) per steradian for a parameter row (g1, g2, alpha, w)."""
    w = params[3]
    value = (1.0 - w) * _draine(mu, params[0], 0.0)
    if w > 0.0:
        value += w * _draine(mu, params[1], params[2])
    return value


@njit(cache=True, inline="always")
def _sample_hg_cos(g, u):
    if abs(g) < 1e-3:
        return 1.0 - 2.0 * u
    s = (1.0 - g * g) / (1.0 - g + 2.0 * g * u)
    return min(1.0, max(-1.0, (1.0 + g * g - s * s) / (2.0 * g)))


@njit(cache=True)
def phase_sample_cos(params, state):
    """A cosine mu distributed by p, and the advanced random state."""
    w = params[3]
    u, state = next_uniform(state)
    if w == 0.0 or u >= w:
        u2, state = next_uniform(state)
        return _sample_hg_cos(params[0], u2), state
    g = params[1]
    alpha = params[2]
    while True:
        u2, state = next_uniform(state)
        mu = _sample_hg_cos(g, u2)
        u3, state = next_uniform(state)
        if u3 * (1.0 + alpha) <= 1.0 + alpha * mu * mu:
            return mu, state


@njit(cache=True)
def phase_sample_direction_from(params, dx, dy, dz, u_cos, u_azimuth, state):
    """As phase_sample_direction, with the azimuth from the given uniform and, for
    plain HG, the cosine too (the Draine mixture's rejection step draws from state):
    for stratified samples, which keep the exact distribution."""
    if params[3] == 0.0:
        mu = _sample_hg_cos(params[0], u_cos)
    else:
        mu, state = phase_sample_cos(params, state)
    nx, ny, nz = direction_around(dx, dy, dz, mu, 2.0 * math.pi * u_azimuth)
    return nx, ny, nz, state


@njit(cache=True)
def phase_sample_direction(params, dx, dy, dz, state):
    """A new direction of propagation after scattering a ray travelling along d."""
    mu, state = phase_sample_cos(params, state)
    u, state = next_uniform(state)
    nx, ny, nz = direction_around(dx, dy, dz, mu, 2.0 * math.pi * u)
    return nx, ny, nz, state
