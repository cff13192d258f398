"""Analytic checks of the path tracer: Beer-Lambert, white furnace, single scattering."""

import math

import numpy as np
import pytest
import torch

from rpnn.render import render_path_traced
from rpnn.rng import seed_state
from rpnn.scene.build import build_render_scene
from rpnn.scene.format import load_scene_file
from rpnn.neural.kernels import scatter_onward
from rpnn.tracing.integrator import sample_collision, total_transmittance
from rpnn.volume.grid import refine_trilinear, trilinear
from scenes import box_matrix, orthographic_camera_down, scene_dict, write_grid, write_scene


def _scene(tmp_path, values, **kwargs):
    vdb = write_grid(tmp_path, values)
    n = values.shape[0]
    path = write_scene(tmp_path, scene_dict(str(vdb), kwargs.pop("matrix", box_matrix(2.0, n)), **kwargs))
    return build_render_scene(load_scene_file(path))


def _optical_depth(medium, origin, direction, length, steps=4000):
    """Midpoint-rule integral of sigma_t along a ray, with the torch trilinear lookup."""
    t = (np.arange(steps) + 0.5) * (length / steps)
    world = origin[None, :] + t[:, None] * direction[None, :]
    world_to_array = np.linalg.inv(medium.array_to_world)
    q = world @ world_to_array[:3, :3].T + world_to_array[:3, 3]
    density = trilinear(medium.values.double(), torch.from_numpy(q)).numpy()
    return medium.extinction * density.sum() * (length / steps)


@pytest.mark.parametrize("density", [0.5, 3.0])
def test_beer_lambert_homogeneous_box(tmp_path, density):
    # A constant 16^3 grid; along an axis the trilinear profile integrates to exactly
    # n voxels, so the optical depth through the box is density * n * voxel = density * 2.
    scene = _scene(tmp_path, np.ones((16, 16, 16), np.float32), density=density)
    values, majorants, rows, _, _ = scene.kernel_arguments()
    expected = math.exp(-density * 2.0)
    n = 20000
    ratio = np.empty(n)
    escaped = 0
    for i in range(n):
        ratio[i], _ = total_transmittance(values, majorants, rows, 0.1, -5.0, 0.2, 0.0, 1.0, 0.0, math.inf,
                                          np.uint64(seed_state(7, 0, i)))
        _, hit, _ = sample_collision(values, majorants, rows, 0.1, -5.0, 0.2, 0.0, 1.0, 0.0, math.inf,
                                     np.uint64(seed_state(8, 0, i)))
        escaped += hit < 0
    assert abs(ratio.mean() - expected) < 4 * ratio.std() / math.sqrt(n) + 1e-9
    sigma = math.sqrt(expected * (1 - expected) / n)
    assert abs(escaped / n - expected) < 4 * sigma


def test_transmittance_heterogeneous_matches_quadrature(tmp_path):
    rng = np.random.default_rng(3)
    values = rng.uniform(0.0, 2.0, (12, 12, 12)).astype(np.float32)
    scene = _scene(tmp_path, values, density=0.8)
    medium = scene.media[0]
    values_l, majorants, rows, _, _ = scene.kernel_arguments()
    origin = np.array([-3.0, -2.0, 0.3])
    direction = np.array([1.0, 0.7, -0.1])
    direction /= np.linalg.norm(direction)
    expected = math.exp(-_optical_depth(medium, origin, direction, 8.0))
    n = 20000
    est = np.empty(n)
    for i in range(n):
        est[i], _ = total_transmittance(values_l, majorants, rows, *origin, *direction, math.inf, np.uint64(seed_state(1, 0, i)))
    assert 0.05 < expected < 0.9
    assert abs(est.mean() - expected) < 4 * est.std() / math.sqrt(n)


@pytest.mark.parametrize("phase", [{"type": "henyey_greenstein", "g": 0.8},
                                   {"type": "mie", "diameter_um": 10.0}])
def test_white_furnace(tmp_path, phase):
    # Albedo 1 under a uniform sky of radiance 1: every path returns exactly 1.
    rng = np.random.default_rng(0)
    values = rng.uniform(0.0, 1.0, (10, 10, 10)).astype(np.float32)
    scene = _scene(tmp_path, values, density=6.0, albedo=(1, 1, 1), sky=(1, 1, 1), phase=phase, max_bounces=100000)
    image = render_path_traced(scene, 8, 0, 100000).rgba
    assert image[..., 3].max() > 0.5  # the camera really sees the medium
    np.testing.assert_allclose(image[..., :3], 1.0, atol=1e-5)


def test_furnace_with_absorption_is_darker(tmp_path):
    values = np.ones((8, 8, 8), np.float32)
    scene = _scene(tmp_path, values, density=4.0, albedo=(0.5, 0.5, 0.5), sky=(1, 1, 1))
    image = render_path_traced(scene, 16, 0, 64).rgba
    seen = image[..., 3] > 0.99
    assert seen.any() and image[seen][:, :3].mean() < 0.9


@pytest.mark.parametrize("g", [0.6, -0.4])
def test_single_scattering_matches_numerical_integral(tmp_path, g):
    rng = np.random.default_rng(5)
    values = rng.uniform(0.2, 1.0, (12, 12, 12)).astype(np.float32)
    toward_sun = np.array([0.6, 0.0, 0.8])
    irradiance = 2.0
    albedo = 0.8
    camera = orthographic_camera_down((0.1, -0.2, 5.0), 1e-4, resolution=(1, 1))
    scene = _scene(tmp_path, values, density=1.2, albedo=(albedo,) * 3, phase={"type": "henyey_greenstein", "g": g},
                   suns=[{"direction": list(-toward_sun), "irradiance": [irradiance] * 3, "angle": 0.0}],
                   camera=camera, max_bounces=0)
    medium = scene.media[0]
    # L = int sigma_t(t) T_cam(t) albedo p(l . d) E T_sun(x(t)) dt along the ray down from z = 5.
    origin = np.array([0.1, -0.2, 5.0])
    d = np.array([0.0, 0.0, -1.0])
    mu = toward_sun @ d
    phase = (1 - g * g) / (4 * math.pi * (1 + g * g - 2 * g * mu) ** 1.5)
    steps = 600
    length = 10.0
    dt = length / steps
    world_to_array = np.linalg.inv(medium.array_to_world)
    total = 0.0
    tau = 0.0
    for i in range(steps):
        x = origin + (i + 0.5) * dt * d
        q = world_to_array[:3, :3] @ x + world_to_array[:3, 3]
        sigma = medium.extinction * float(trilinear(medium.values.double(), torch.from_numpy(q[None]))[0])
        t_cam = math.exp(-(tau + 0.5 * sigma * dt))
        t_sun = math.exp(-_optical_depth(medium, x, toward_sun, 6.0, steps=300))
        total += sigma * t_cam * albedo * phase * irradiance * t_sun * dt
        tau += sigma * dt
    samples = 40000
    image = render_path_traced(scene, samples, 3, 0).rgba
    # Per-sample spread bounded by the largest single-sample contribution (albedo p E).
    assert image[0, 0, 0] == pytest.approx(total, rel=0.03)
    assert total > 0.01


@pytest.mark.parametrize("g", [0.0, 0.6])
def test_scatter_onward_is_a_random_walk_with_exponential_steps(tmp_path, g):
    # Deep inside a homogeneous box (400 mean free paths across) every bounce collides
    # after an Exp(sigma) step in a direction drawn from the phase function around the
    # previous one, so over two bounces from direction d0:
    #   E[(x2 - x0) . d0] = (g + g^2) / sigma   (the mean cosine composes: E[d2 . d0] = g^2)
    #   E[|x2 - x0|^2] = (4 + 2 g) / sigma^2    (E l^2 = 2 / sigma^2, E l1 l2 = 1 / sigma^2, E d1 . d2 = g)
    sigma = 200.0
    albedo = 0.9
    scene = _scene(tmp_path, np.ones((16, 16, 16), np.float32), density=sigma, albedo=(albedo,) * 3,
                   phase={"type": "henyey_greenstein", "g": g})
    values, majorants, rows, _, _ = scene.kernel_arguments()
    n = 40000
    d0 = np.array([1.0, 2.0, 2.0]) / 3.0  # off the axes: the phase must be sampled around d0
    points = np.zeros((n, 3))
    directions = np.tile(d0, (n, 1))
    phases = np.tile(scene.media[0].phase, (n, 1))
    for bounces in (1, 2):
        hit = np.zeros(n, dtype=np.bool_)
        position, direction, throughput = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        scatter_onward(values, majorants, rows, points, directions, phases, np.arange(n), bounces, 3, 0, hit,
                       position, direction, throughput)
        assert hit.all()
        np.testing.assert_allclose(throughput, albedo ** bounces, rtol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(direction, axis=1), 1.0, rtol=1e-9)
        step = position @ d0
        if bounces == 1:  # one step: along the returned direction, E l = 1 / sigma, E[d1 . d0] = g
            lengths = np.linalg.norm(position, axis=1)
            np.testing.assert_allclose(position, lengths[:, None] * direction, atol=1e-9)
            assert lengths.mean() == pytest.approx(1.0 / sigma, rel=0.03)
            expected_along, expected_square = g / sigma, 2.0 / sigma ** 2
        else:
            expected_along, expected_square = (g + g * g) / sigma, (4.0 + 2.0 * g) / sigma ** 2
        square = (position ** 2).sum(axis=1)
        assert abs(step.mean() - expected_along) < 4 * step.std() / math.sqrt(n)
        assert abs(square.mean() - expected_square) < 4 * square.std() / math.sqrt(n)


def test_scatter_onward_stratifies_the_first_bounce_over_a_pixels_samples(tmp_path):
    # 64 samples of each of 300 pixels: with the pixel as stratum, a pixel's bounce
    # directions cover the phase function evenly, so its mean cosine to the incoming
    # direction scatters far less between pixels than 64 independent directions' would
    # (a new stratum per sample); both follow HG exactly (mean cosine g). HG's steep
    # inverse CDF near backscatter keeps the gain at about 4x here.
    g = 0.857
    scene = _scene(tmp_path, np.ones((16, 16, 16), np.float32), density=200.0,
                   phase={"type": "henyey_greenstein", "g": g})
    values, majorants, rows, _, _ = scene.kernel_arguments()
    pixels, samples = 300, 64
    d0 = np.array([1.0, 2.0, 2.0]) / 3.0
    points, directions = np.zeros((pixels, 3)), np.tile(d0, (pixels, 1))
    phases = np.tile(scene.media[0].phase, (pixels, 1))

    def mean_cosines(strata_of_sample):
        cosines = np.zeros((samples, pixels))
        for k in range(samples):
            hit = np.zeros(pixels, dtype=np.bool_)
            position, direction, throughput = np.zeros((pixels, 3)), np.zeros((pixels, 3)), np.zeros((pixels, 3))
            scatter_onward(values, majorants, rows, points, directions, phases, strata_of_sample(k), 1, 5, k, hit,
                           position, direction, throughput)
            assert hit.all()
            cosines[k] = direction @ d0
        return cosines

    stratified = mean_cosines(lambda k: np.arange(pixels))
    independent = mean_cosines(lambda k: np.arange(pixels) + (k + 1) * pixels)
    for cosines in (stratified, independent):
        assert cosines.mean() == pytest.approx(g, abs=0.01)
    assert stratified.mean(axis=0).var() < 0.5 * independent.mean(axis=0).var()  # measured: 0.26x


def test_a_dense_cloud_renders_the_same_on_a_grid_of_half_the_voxel_size(tmp_path):
    # Cycles renders a dense cloud of coarse voxels brighter than its 2x refined grid
    # (docs/benchmarks.md, "Dense clouds of coarse voxels"); the trilinear field
    # is the same, so our tracer must not change: a voxel-size-dependent majorant, stencil
    # or centre convention would. A full coarse voxel is 9 mean free paths thick.
    axis = np.linspace(-1.0, 1.0, 10)
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
    coarse = np.clip(1.8 * (0.9 - np.sqrt(x * x + 1.5 * y * y + 3.0 * z * z)), 0.0, 1.0).astype(np.float32)
    h, lo = 0.2, -0.9  # voxel centres of the coarse grid from -0.9 to 0.9
    grids = {"coarse": (coarse, h), "fine": (refine_trilinear(coarse), h / 2)}
    sun = {"direction": [0.3, 0.5, -0.81], "irradiance": [3.0, 3.0, 3.0], "angle": 0.0}
    means, alphas = {}, {}
    for name, (values, voxel) in grids.items():
        vdb = write_grid(tmp_path, values, f"{name}.vdb")
        matrix = [[voxel, 0, 0, lo], [0, voxel, 0, lo], [0, 0, voxel, lo], [0, 0, 0, 1]]
        data = scene_dict(str(vdb), matrix, density=45.0, albedo=(0.95, 0.95, 0.95), suns=[sun],
                          phase={"type": "henyey_greenstein", "g": 0.6}, samples=64, max_bounces=256,
                          camera=orthographic_camera_down((0.0, 0.0, 3.0), 2.0, (12, 12)))
        scene = build_render_scene(load_scene_file(write_scene(tmp_path, data, f"{name}.json")))
        rgba = render_path_traced(scene, 8192, 5, 256).rgba
        means[name], alphas[name] = rgba[..., :3].mean(), rgba[..., 3]
    assert means["fine"] == pytest.approx(means["coarse"], rel=0.02)  # each mean has about 0.5% noise
    assert alphas["fine"].mean() == pytest.approx(alphas["coarse"].mean(), abs=0.01)  # the same silhouette


def test_refining_a_grid_keeps_its_trilinear_field():
    values = np.random.default_rng(4).uniform(0.0, 1.0, (5, 4, 6)).astype(np.float32)
    fine = refine_trilinear(values)
    assert fine.shape == (9, 7, 11)
    q = torch.from_numpy(np.random.default_rng(5).uniform(0.0, 1.0, (200, 3)) * np.array([4, 3, 5]))
    np.testing.assert_allclose(trilinear(torch.from_numpy(fine), 2.0 * q).numpy(),
                               trilinear(torch.from_numpy(values), q).numpy(), rtol=1e-5, atol=1e-6)
