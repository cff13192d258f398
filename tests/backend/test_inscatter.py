"""The L_i estimator: what it includes and excludes, and honest confidence intervals."""

import numpy as np

from rpnn.phase import henyey_greenstein
from rpnn.scene.build import build_render_scene
from rpnn.scene.format import load_scene_file
from rpnn.tracing.inscatter import estimate_inscattered
from scenes import box_matrix, scene_dict, write_grid, write_scene

SUN = {"direction": [0.0, 0.3, -1.0], "irradiance": [1.0, 1.0, 1.0], "angle": 0.0}


def _scene(tmp_path, **kwargs):
    rng = np.random.default_rng(4)
    values = rng.uniform(0.3, 1.0, (10, 10, 10)).astype(np.float32)
    path = write_scene(tmp_path, scene_dict(str(write_grid(tmp_path, values)), box_matrix(2.0, 10), **kwargs))
    return build_render_scene(load_scene_file(path))


def _queries(n, seed=0):
    rng = np.random.default_rng(seed)
    points = rng.uniform(-0.7, 0.7, (n, 3))
    directions = rng.normal(size=(n, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return points, directions, np.tile(henyey_greenstein(0.7), (n, 1))


def test_white_furnace_inscattered_radiance_is_one(tmp_path):
    scene = _scene(tmp_path, density=3.0, albedo=(1, 1, 1), sky=(1, 1, 1))
    est = estimate_inscattered(scene, *_queries(20), max_bounces=10000)
    np.testing.assert_allclose(est.mean, 1.0, atol=1e-6)


def test_uncollided_sun_is_excluded(tmp_path):
    # With single scattering only, everything beyond x is cut: L_i is exactly zero
    # although the sun lights x directly.
    scene = _scene(tmp_path, density=3.0, suns=[SUN])
    est = estimate_inscattered(scene, *_queries(20), max_bounces=0)
    assert np.all(est.mean == 0.0)
    multiple = estimate_inscattered(scene, *_queries(20), max_bounces=64, relative_half_width=0.1)
    assert np.all(multiple.mean > 0.0)


def test_confidence_intervals_cover_the_converged_value(tmp_path):
    scene = _scene(tmp_path, density=4.0, albedo=(0.95, 0.9, 0.85), suns=[SUN], sky=(0.1, 0.1, 0.2))
    queries = _queries(60, seed=1)
    est = estimate_inscattered(scene, *queries, max_bounces=64, relative_half_width=0.05, seed=1)
    ref = estimate_inscattered(scene, *queries, max_bounces=64, relative_half_width=0.01, seed=2)
    lum = est.mean.mean(axis=1)
    rel_hw = est.half_width.mean(axis=1) / lum
    assert np.median(rel_hw) < 0.06
    covered = np.abs(est.mean - ref.mean) <= np.hypot(est.half_width, ref.half_width)
    # Nominal 95% per channel; allow for sampling slack over 180 intervals.
    assert covered.mean() > 0.88
    assert np.all(est.samples >= 32)
