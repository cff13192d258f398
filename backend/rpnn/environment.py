"""Light from the whole sky: a uniform radiance or an equirectangular environment map,
packed into one float64 array for the kernels, with importance sampling of the map
(docs/sky.md).

Mapping (Cycles' equirectangular Environment Texture): a direction d is looked up at
m = Rz(rotation) d; column u = (pi - atan2(m.y, m.x)) / 2pi from the left, so +X is
the image centre; row theta / pi * height from the top, theta = acos(m.z), so row 0 is
the zenith. Radiance is constant over a pixel (Cycles' Closest interpolation).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import OpenEXR
from numba import njit

from .atomic import check_input_file
from .errors import RpnnError
from .image_io import read_exr
from .rng import next_uniform

# Packed layout: width (0 = uniform sky), height, uniform RGB radiance, cos and sin of the
# rotation, 1 if any light at all; then the map's RGB rows (row 0 = zenith), the marginal
# CDF over rows (height + 1) and each row's conditional CDF over columns (width + 1).
ENV_WIDTH = 0
ENV_HEIGHT = 1
ENV_RADIANCE = 2
ENV_COS = 5
ENV_SIN = 6
ENV_LIT = 7
ENV_HEADER = 8
# Rec. 709 luminance: the sampling density follows it.
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
# float64 pixels and CDFs packed, the float32 planes read and the sampling weights: bytes per map pixel.
BYTES_PER_MAP_PIXEL = 3 * 8 + 8 + 4 * 4 + 8
MAX_MAP_SIDE = 65536
MAP_FIX = "give an equirectangular RGB OpenEXR image (e.g. baked by the add-on), width twice the height"


@dataclass
class EnvironmentMap:
    """An equirectangular radiance map, W/(m^2 sr), strength applied."""

    pixels: np.ndarray  # (H, W, 3) float64, row 0 = zenith
    rotation: float = 0.0  # radians about +Z, as a Mapping node's Rotation Z in front of the texture


def pack_environment(radiance, environment: EnvironmentMap | None = None) -> np.ndarray:
    """The kernels' sky: uniform RGB `radiance`, or `environment` (then radiance is unused)."""
    header = np.zeros(ENV_HEADER)
    if environment is None:
        header[ENV_RADIANCE:ENV_RADIANCE + 3] = np.asarray(radiance, dtype=np.float64)
        header[ENV_COS] = 1.0
        header[ENV_LIT] = float(np.max(header[ENV_RADIANCE:ENV_RADIANCE + 3]) > 0.0)
        return header
    pixels = np.ascontiguousarray(environment.pixels, dtype=np.float64)
    height, width, _ = pixels.shape
    sin_theta = np.sin((np.arange(height) + 0.5) * math.pi / height)
    weight = (pixels @ LUMINANCE) * sin_theta[:, None]
    row_sums = weight.sum(axis=1)
    total = row_sums.sum()
    header[ENV_WIDTH] = width
    header[ENV_HEIGHT] = height
    header[ENV_COS] = math.cos(environment.rotation)
    header[ENV_SIN] = math.sin(environment.rotation)
    header[ENV_LIT] = float(total > 0.0)
    marginal = np.zeros(height + 1)
    conditional = np.zeros((height, width + 1))
    if total > 0.0:
        marginal[1:] = np.cumsum(row_sums) / total
        marginal[-1] = 1.0
        lit = row_sums > 0.0
        conditional[lit, 1:] = np.cumsum(weight[lit], axis=1) / row_sums[lit, None]
        conditional[lit, -1] = 1.0
    return np.concatenate([header, pixels.ravel(), marginal, conditional.ravel()])


def environment_bytes(width: int, height: int) -> int:
    return width * height * BYTES_PER_MAP_PIXEL


def load_environment_map(path: Path, strength: float, rotation: float, max_light: float,
                         max_bytes: int | None = None, budget_fix: str = "") -> EnvironmentMap:
    """Read `path` (RGB OpenEXR) as a radiance map times `strength`; refuses what the
    kernels cannot use, each with a fix: not a readable EXR, no RGB, too large for
    `max_bytes`, non-finite or negative pixels, brighter than `max_light`."""
    what = "sky.map: environment map"
    path = check_input_file(path, what)
    try:
        with OpenEXR.File(os.fspath(path), header_only=True) as exr:
            window = exr.header()["dataWindow"]
    except Exception as exc:
        raise RpnnError(f"{what} '{path}' is not a readable OpenEXR file ({exc})", MAP_FIX) from exc
    (x0, y0), (x1, y1) = (tuple(int(v) for v in corner) for corner in window)
    width, height = x1 - x0 + 1, y1 - y0 + 1
    if min(width, height) < 1 or max(width, height) > MAX_MAP_SIDE:
        raise RpnnError(f"{what} '{path}' is {width}x{height} pixels; each side must be in [1, {MAX_MAP_SIDE}]",
                        MAP_FIX)
    needed = environment_bytes(width, height)
    if max_bytes is not None and needed > max_bytes:
        raise RpnnError(f"{what} '{path}' ({width}x{height}) needs about {needed / 2**20:.0f} MiB, over the memory "
                        f"left for it ({max_bytes / 2**20:.0f} MiB)",
                        budget_fix or "bake the sky at a lower resolution")

    try:
        rgb = read_exr(path)[..., :3].astype(np.float64)
    except RpnnError as exc:
        raise RpnnError(f"{what}: {exc.problem}", MAP_FIX) from exc
    bad = int(np.count_nonzero(~np.isfinite(rgb).all(axis=-1)))
    if bad:
        raise RpnnError(f"{what} '{path}' has {bad} pixel{'s' * (bad != 1)} with NaN or infinite values",
                        "repair or re-bake the map (Blender's Image Editor shows the pixels)")
    negative = int(np.count_nonzero((rgb < 0.0).any(axis=-1)))
    if negative:
        raise RpnnError(f"{what} '{path}' has {negative} pixel{'s' * (negative != 1)} with negative radiance",
                        "clamp the map to >= 0 (light cannot be negative)")
    brightest = float(rgb.max(initial=0.0)) * strength
    if brightest > max_light:
        raise RpnnError(f"{what} '{path}': its brightest pixel times sky.strength is {brightest:g}, more than "
                        f"{max_light:g}, where a render could overflow float32", "lower sky.strength")
    rgb *= strength  # in place: the map may be as large as the memory budget allows
    return EnvironmentMap(rgb, rotation)


@njit(cache=True, inline="always")
def environment_has_map(env):
    return env[ENV_WIDTH] > 0.0


@njit(cache=True, inline="always")
def environment_is_black(env):
    return env[ENV_LIT] == 0.0


@njit(cache=True, inline="always")
def _map_coordinates(env, dx, dy, dz):
    """(row, column, sin theta) of direction d in the map."""
    width = int(env[ENV_WIDTH])
    height = int(env[ENV_HEIGHT])
    c = env[ENV_COS]
    s = env[ENV_SIN]
    mx = c * dx - s * dy
    my = s * dx + c * dy
    mz = min(1.0, max(-1.0, dz))
    theta = math.acos(mz)
    u = (math.pi - math.atan2(my, mx)) / (2.0 * math.pi)
    row = min(height - 1, int(theta / math.pi * height))
    column = min(width - 1, max(0, int(u * width)))
    return row, column, math.sqrt(max(0.0, 1.0 - mz * mz))


@njit(cache=True)
def environment_radiance(env, dx, dy, dz):
    """RGB radiance arriving from direction d (d points toward the sky)."""
    if not environment_has_map(env):
        return env[ENV_RADIANCE], env[ENV_RADIANCE + 1], env[ENV_RADIANCE + 2]
    row, column, _ = _map_coordinates(env, dx, dy, dz)
    k = ENV_HEADER + 3 * (row * int(env[ENV_WIDTH]) + column)
    return env[k], env[k + 1], env[k + 2]


@njit(cache=True, inline="always")
def _pdf_at(env, row, column, sin_theta):
    width = int(env[ENV_WIDTH])
    height = int(env[ENV_HEIGHT])
    if sin_theta <= 0.0:
        return 0.0
    marginal = ENV_HEADER + 3 * width * height
    conditional = marginal + height + 1 + row * (width + 1)
    p_row = env[marginal + row + 1] - env[marginal + row]
    p_column = env[conditional + column + 1] - env[conditional + column]
    return p_row * p_column * width * height / (2.0 * math.pi * math.pi * sin_theta)


@njit(cache=True)
def environment_pdf(env, dx, dy, dz):
    """Solid-angle density of sample_environment at direction d (0 for a uniform sky,
    which is never sampled)."""
    if not environment_has_map(env) or environment_is_black(env):
        return 0.0
    row, column, sin_theta = _map_coordinates(env, dx, dy, dz)
    return _pdf_at(env, row, column, sin_theta)


@njit(cache=True, inline="always")
def _search(env, start, count, u):
    """The largest i in [0, count) with env[start + i] <= u (a CDF of count + 1 entries)."""
    low = 0
    high = count
    while high - low > 1:
        mid = (low + high) // 2
        if env[start + mid] <= u:
            low = mid
        else:
            high = mid
    return low


@njit(cache=True, inline="always")
def _invert_cdf(env, start, count, u):
    """The bin of u in the CDF at env[start:start + count + 1] and u's fraction across
    it; bin -1 where the bin is empty (nothing can be drawn there)."""
    i = _search(env, start, count, u)
    low = env[start + i]
    span = env[start + i + 1] - low
    if span <= 0.0:
        return -1, 0.0
    return i, min(1.0, max(0.0, (u - low) / span))


@njit(cache=True)
def sample_environment(env, state):
    """A direction toward the sky drawn by the map's luminance x sin(theta), piecewise
    constant per pixel: (dx, dy, dz, pdf per steradian, r, g, b radiance, state);
    pdf 0 where nothing can be drawn."""
    u1, state = next_uniform(state)
    u2, state = next_uniform(state)
    dx, dy, dz, pdf, r, g, b = sample_environment_from(env, u1, u2)
    return dx, dy, dz, pdf, r, g, b, state


@njit(cache=True)
def sample_environment_from(env, u1, u2):
    """As sample_environment, from the uniforms u1 (row) and u2 (column): for
    stratified draws, which keep the distribution."""
    width = int(env[ENV_WIDTH])
    height = int(env[ENV_HEIGHT])
    marginal = ENV_HEADER + 3 * width * height
    row, fv = _invert_cdf(env, marginal, height, u1)
    if row < 0:
        return 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0
    column, fu = _invert_cdf(env, marginal + height + 1 + row * (width + 1), width, u2)
    if column < 0:
        return 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0
    theta = (row + fv) / height * math.pi
    phi = math.pi - 2.0 * math.pi * (column + fu) / width
    sin_theta = math.sin(theta)
    mx = sin_theta * math.cos(phi)
    my = sin_theta * math.sin(phi)
    mz = math.cos(theta)
    c = env[ENV_COS]
    s = env[ENV_SIN]
    # World direction: the inverse rotation of the lookup's Rz(rotation).
    dx = c * mx + s * my
    dy = -s * mx + c * my
    pdf = _pdf_at(env, row, column, sin_theta)
    k = ENV_HEADER + 3 * (row * width + column)
    return dx, dy, mz, pdf, env[k], env[k + 1], env[k + 2]


@njit(cache=True, inline="always")
def power_heuristic(pdf_a, pdf_b):
    """MIS weight of a sample drawn with density pdf_a against a strategy with pdf_b."""
    a = pdf_a * pdf_a
    return a / (a + pdf_b * pdf_b) if a > 0.0 else 0.0


@njit(cache=True)
def sample_sky_directions(env, uniforms, directions, weights):
    """Sky directions from uniforms (N, K, 2) into directions (N, K, 3) toward the sky and
    weights (N, K, 3) radiance / pdf: the map's importance sampling, or uniform over the
    sphere for a uniform sky (weight 4 pi L)."""
    has_map = environment_has_map(env)
    for i in range(uniforms.shape[0]):
        for k in range(uniforms.shape[1]):
            u1 = uniforms[i, k, 0]
            u2 = uniforms[i, k, 1]
            if has_map:
                dx, dy, dz, pdf, r, g, b = sample_environment_from(env, u1, u2)
                w = 1.0 / pdf if pdf > 0.0 else 0.0
            else:
                dz = 1.0 - 2.0 * u1
                s = math.sqrt(max(0.0, 1.0 - dz * dz))
                dx = s * math.cos(2.0 * math.pi * u2)
                dy = s * math.sin(2.0 * math.pi * u2)
                r, g, b = env[ENV_RADIANCE], env[ENV_RADIANCE + 1], env[ENV_RADIANCE + 2]
                w = 4.0 * math.pi
            directions[i, k, 0] = dx
            directions[i, k, 1] = dy
            directions[i, k, 2] = dz
            weights[i, k, 0] = w * r
            weights[i, k, 1] = w * g
            weights[i, k, 2] = w * b


def painted_sky(width: int = 64) -> np.ndarray:
    """The project's own test HDRI, (width / 2, width, 3) W/(m^2 sr): a blue zenith
    fading to a pale horizon, dark ground, two cloud patches and a small bright sun at
    about 34 degrees elevation, asymmetric in azimuth."""
    height = width // 2
    rows, columns = np.mgrid[0:height, 0:width]
    elevation = 90.0 - (rows + 0.5) / height * 180.0
    t = np.clip(elevation / 90.0, 0.0, 1.0)[..., None]
    sky = (1 - t) * np.array([0.8, 0.85, 0.9]) + t * np.array([0.15, 0.3, 0.7])
    pixels = np.where(elevation[..., None] > 0, sky, np.array([0.06, 0.05, 0.04]))
    scale = width / 64
    pixels[int(8 * scale):int(11 * scale), int(20 * scale):int(27 * scale)] = (1.2, 1.2, 1.25)
    pixels[int(12 * scale):int(14 * scale), int(40 * scale):int(50 * scale)] = (0.9, 0.9, 0.95)
    # The sun: n x n pixels whose radiance x solid angle is the 64-wide map's one pixel's
    # (the same power at any width; a pixel's solid angle goes as 1 / width^2).
    n = max(1, round(scale))
    row, column = int(9 * scale), int(12 * scale)
    pixels[row:row + n, column:column + n] = np.array([60.0, 55.0, 45.0]) * scale**2 / n**2
    return pixels
