"""Forced first scattering (rpnn.tracing.forced): the majorant's inverse, and the
estimator's agreement with delta tracking where a cloud is thin, dense and in between."""

import numpy as np
import pytest
from numba import njit

from rpnn.scene.build import build_render_scene
from rpnn.scene.format import load_scene_file
from rpnn.tracing.image import DELTA_TRACKED, FORCED, SKIPPED, render_samples
from rpnn.rng import seed_state
from rpnn.tracing.medium import (density_at, majorant_depth, ratio_tracked_collision, to_array_direction,
                                 to_array_space)
from rpnn.volume.grid import CELL, EXTINCTION
from rpnn.volume.procedural import CloudShape, cumulus
from scenes import box_matrix, perspective_camera, scene_dict, write_grid, write_scene

SUN = {"direction": [0.3, 0.6, -0.74], "irradiance": [3.0, 3.0, 3.0], "angle": 0.0}


def _scene(tmp_path, sky=(0.0, 0.0, 0.0), density=40.0, resolution=(24, 18)):
    values = cumulus(CloudShape(resolution=32, noise_octaves=3), seed=5)
    data = scene_dict(str(write_grid(tmp_path, values)), box_matrix(2.0, 32), density=density, albedo=(0.95, 0.9, 0.85),
                      phase={"type": "henyey_greenstein", "g": 0.5}, suns=[SUN], sky=sky,
                      camera=perspective_camera((0, -4.5, 0), resolution, focal_length_mm=80.0))
    return build_render_scene(load_scene_file(write_scene(tmp_path, data)))


def _along(scene, origin, direction, t):
    """Majorant and true extinction at distances t along the ray, in numpy (the
    majorant inside the box the trackers walk: one voxel around the voxel centres)."""
    values, majorants, rows, _, _ = scene.kernel_arguments()
    row = rows[0]
    q = np.array(to_array_space(row, *origin))[None] + t[:, None] * np.array(to_array_direction(row, *direction))
    cells = np.floor((q + 1.0) / row[CELL]).astype(int)
    inside = np.all((q >= -1.0) & (q <= np.array(values[0].shape)), axis=1)
    mu = np.zeros(len(t))
    mu[inside] = majorants[0][tuple(cells[inside].T)] * row[EXTINCTION]
    return mu, _densities(values[0], q) * row[EXTINCTION]


@njit
def _densities(values, q):
    out = np.empty(len(q))
    for i in range(len(q)):
        out[i] = density_at(values, q[i, 0], q[i, 1], q[i, 2])
    return out


def test_ratio_tracked_collision_estimates_the_collision_integral(tmp_path):
    scene = _scene(tmp_path, density=1.0)
    values, majorants, rows, _, _ = scene.kernel_arguments()
    origin, direction = np.array([0.1, -4.5, 0.05]), np.array([0.05, 1.0, -0.1])
    direction /= np.linalg.norm(direction)
    # By quadrature: fine midpoint steps through the grid's box and beyond.
    step = 2e-4
    t = np.arange(0.0, 9.0, step) + step / 2
    mu, sigma = _along(scene, origin, direction, t)
    assert np.all(sigma <= mu + 1e-9)
    depth = majorant_depth(values[0], majorants[0], rows[0], *origin, *direction)
    assert depth == pytest.approx(mu.sum() * step, rel=1e-3)
    transmittance = np.exp(-np.cumsum(sigma) * step)
    assert 0.1 < transmittance[-1] < 0.9  # neither empty nor opaque: both terms matter
    middle = np.median(t[sigma > 0])  # the front half of the cloud along the ray ends here
    expected = np.array([1.0 - transmittance[-1], (sigma * transmittance * (t < middle)).sum() * step,
                         transmittance[-1]])
    # Many independent walks at two rates (the majorant, and 16 tentative points per
    # unit of it): sum(w), sum(w) x [chosen in the front half], T(0, inf).
    for rate_scale in (1.0, 16.0 / depth):
        draws = _walks(values[0], majorants[0], rows[0], origin, direction, rate_scale, middle, 20000)
        mean, error = draws.mean(0), draws.std(0) / np.sqrt(len(draws))
        assert np.all(np.abs(mean - expected) < 4 * error + 1e-3 * expected), (rate_scale, mean, expected, error)
    assert majorant_depth(values[0], majorants[0], rows[0], 5.0, -4.5, 0.0, 0.0, 1.0, 0.0) == 0.0  # misses the grid


@njit
def _walks(values, majorant, row, origin, direction, rate_scale, middle, n):
    """n independent walks, each (sum(w), sum(w) if the chosen point is before
    `middle` else 0, T)."""
    out = np.empty((n, 3))
    for i in range(n):
        total, chosen, transmittance, _ = ratio_tracked_collision(values, majorant, row, origin[0], origin[1],
                                                                  origin[2], direction[0], direction[1], direction[2],
                                                                  rate_scale, seed_state(7, 0, i))
        out[i, 0] = total
        out[i, 1] = total if chosen < middle else 0.0
        out[i, 2] = transmittance
    return out


def _passes(forced, scene, max_bounces, samples, passes, seed):
    """Per pass the mean of `samples` samples per pixel, every pixel forced or every one
    delta tracked: (passes, H, W, 4)."""
    args, cam = scene.kernel_arguments(), scene.camera.packed()
    everywhere = np.full((scene.camera.height, scene.camera.width), FORCED if forced else DELTA_TRACKED, dtype=np.int8)
    out = []
    for p in range(passes):
        accum = np.zeros((scene.camera.height, scene.camera.width, 4))
        render_samples(*args, cam, seed, p * samples, (p + 1) * samples, 1, everywhere, max_bounces, accum)
        out.append(accum / samples)
    return np.array(out)


@pytest.mark.parametrize("density, max_bounces, sky, delta_samples, forced_samples", [
    (1.0, 1, (0.0, 0.0, 0.0), 1024, 256),  # thin everywhere: the regime it is for
    (40.0, 0, (0.0, 0.0, 0.0), 512, 512),  # thin halo, partly covered edges, opaque core
    (4.0, 1, (0.2, 0.3, 0.5), 256, 128),  # the sky behind the cloud and after a bounce
])
def test_forced_first_scattering_agrees_with_delta_tracking(tmp_path, density, max_bounces, sky, delta_samples,
                                                            forced_samples):
    # The two estimators target the same image: in thin, partly covered and opaque
    # pixels alike their means agree within their joint noise (|z| < 4 on each class's
    # sum, per channel and alpha; a 5% change of one channel's albedo in the
    # forced estimator's sun term fails it). In the thin pixels, which it is for,
    # the forced one is the less noisy per sample (in colour under a black sky: the sky
    # seen through them is as noisy either way).
    scene = _scene(tmp_path, sky, density)
    passes = 16
    delta = _passes(False, scene, max_bounces, delta_samples, passes, seed=3)
    forced = _passes(True, scene, max_bounces, forced_samples, passes, seed=4)
    # Classified by an independent image: by either one's own noise would bias its sums.
    alpha = _passes(True, scene, 0, 64, 1, seed=5)[0, ..., 3]
    classes = {"thin": (alpha > 1e-4) & (alpha < 0.05), "partly": (alpha >= 0.05) & (alpha < 0.95),
               "opaque": alpha >= 0.95}
    checked = 0
    for name, region in classes.items():
        if region.sum() < 10:
            continue
        checked += 1
        d, f = delta[:, region].sum(1), forced[:, region].sum(1)  # (passes, 4)
        z = (f.mean(0) - d.mean(0)) / np.sqrt(f.var(0, ddof=1) / passes + d.var(0, ddof=1) / passes)
        assert np.all(np.abs(z) < 4.0), (name, z)
    assert checked >= 2
    thin = classes["thin"]
    assert thin.sum() >= 10
    for channels in (slice(0, 3), 3) if not any(sky) else (3,):
        per_sample = {name: image[:, thin, channels].var(0).sum() * samples
                      for name, image, samples in (("delta", delta, delta_samples), ("forced", forced, forced_samples))}
        assert per_sample["forced"] < 0.5 * per_sample["delta"]


def test_mixed_estimators_equal_the_single_estimator_images_pixel_by_pixel(tmp_path):
    # `rpnn bench rpnn` builds its references from a kept delta-tracked image and the
    # forced one of the halo pixels only: that is the image traced with both codes at
    # once only if a pixel's samples never depend on the other pixels' estimators.
    scene = _scene(tmp_path)
    args, cam = scene.kernel_arguments(), scene.camera.packed()
    shape = (scene.camera.height, scene.camera.width)
    codes = np.random.default_rng(1).integers(0, 3, shape).astype(np.int8)  # every code, scattered
    images = {}
    for name, estimators in (("mixed", codes), ("delta", np.full(shape, DELTA_TRACKED, dtype=np.int8)),
                             ("forced", np.full(shape, FORCED, dtype=np.int8))):
        accum = np.full(shape + (4,), 0.25)  # skipped pixels keep what they hold
        render_samples(*args, cam, 7, 0, 8, 1, estimators, 1, accum)
        images[name] = accum
    mixed = images["mixed"]
    np.testing.assert_array_equal(mixed[codes == DELTA_TRACKED], images["delta"][codes == DELTA_TRACKED])
    np.testing.assert_array_equal(mixed[codes == FORCED], images["forced"][codes == FORCED])
    np.testing.assert_array_equal(mixed[codes == SKIPPED], 0.25)
    assert not np.array_equal(images["delta"], images["forced"])  # the two estimators' images differ
