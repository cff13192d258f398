"""Light from an environment map (rpnn.environment): the sampling density against its
evaluation, the mapping's conventions, the estimator against physics and against the
uniform sky, and the scene file's refusals of bad maps."""

import math

import numpy as np
import pytest
from numba import njit

from rpnn.environment import (EnvironmentMap, environment_pdf, environment_radiance, pack_environment,
                              sample_environment)
from rpnn.errors import RpnnError
from rpnn.image_io import write_exr
from rpnn.render import render_path_traced
from rpnn.rng import seed_state
from rpnn.scene.build import build_render_scene
from rpnn.scene.format import load_scene_file, parse_scene
from rpnn.tracing.image import FORCED
from scenes import box_matrix, orthographic_camera_down, perspective_camera, scene_dict, write_grid, write_scene

SUN = {"direction": [0.3, 0.6, -0.74], "irradiance": [2.0, 2.0, 2.0], "angle": 0.0}


def _test_map(width=32, height=16, seed=0):
    """A non-uniform map: random pixels, a bright spot and a black bottom row."""
    rng = np.random.default_rng(seed)
    pixels = rng.uniform(0.0, 1.0, (height, width, 3)) * np.array([0.6, 0.8, 1.0])
    pixels[3, 5] = (40.0, 30.0, 20.0)
    pixels[-1] = 0.0
    return pixels


def _write_map(folder, pixels, name="sky.exr"):
    rgba = np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,))], axis=-1)
    write_exr(folder / name, rgba)
    return name


def _solid_angles(height, width):
    """Solid angle of every pixel of an equirectangular map."""
    edges = np.cos(np.arange(height + 1) * math.pi / height)
    return np.repeat(((edges[:-1] - edges[1:]) * 2.0 * math.pi / width)[:, None], width, axis=1)


@njit
def _draw(env, n, seed):
    out = np.empty((n, 7))
    for i in range(n):
        state = seed_state(seed, 0, i)
        dx, dy, dz, pdf, r, g, b, state = sample_environment(env, state)
        out[i] = (dx, dy, dz, pdf, r, g, b)
    return out


@njit
def _evaluate(env, directions):
    out = np.empty((len(directions), 4))
    for i in range(len(directions)):
        d = directions[i]
        r, g, b = environment_radiance(env, d[0], d[1], d[2])
        out[i] = (r, g, b, environment_pdf(env, d[0], d[1], d[2]))
    return out


def _pixel_of(directions, height, width, rotation):
    """Row and column of world directions in the map (the documented convention)."""
    c, s = math.cos(rotation), math.sin(rotation)
    mx = c * directions[:, 0] - s * directions[:, 1]
    my = s * directions[:, 0] + c * directions[:, 1]
    theta = np.arccos(np.clip(directions[:, 2], -1.0, 1.0))
    u = (math.pi - np.arctan2(my, mx)) / (2.0 * math.pi)
    return (np.minimum(height - 1, (theta / math.pi * height).astype(int)),
            np.clip((u * width).astype(int), 0, width - 1))


def test_sampled_directions_follow_the_evaluated_pdf():
    # Chi-square of the sampled directions per pixel against the expected counts, the
    # evaluated pdf integrated over each pixel (a 4x4 midpoint rule of pdf x sin theta).
    height, width, rotation = 16, 32, 0.7
    env = pack_environment(None, EnvironmentMap(_test_map(width, height), rotation))
    n = 400_000
    drawn = _draw(env, n, 3)
    rows, columns = _pixel_of(drawn[:, :3], height, width, rotation)
    observed = np.bincount(rows * width + columns, minlength=height * width).reshape(height, width)
    k = 4
    f = (np.arange(k) + 0.5) / k
    theta = ((np.arange(height)[:, None] + f[None, :]) / height * math.pi).ravel()
    phi = math.pi - 2.0 * math.pi * ((np.arange(width)[:, None] + f[None, :]) / width).ravel()
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    mx, my = np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph)
    c, s = math.cos(rotation), math.sin(rotation)
    world = np.stack([c * mx + s * my, -s * mx + c * my, np.cos(th)], axis=-1).reshape(-1, 3)
    pdf = _evaluate(env, world)[:, 3].reshape(height * k, width * k)
    cell = (math.pi / height / k) * (2.0 * math.pi / width / k)
    mass = (pdf * np.sin(th) * cell).reshape(height, k, width, k).sum(axis=(1, 3))
    assert abs(mass.sum() - 1.0) < 1e-3  # the pdf integrates to 1 over the sphere
    expected = mass * n
    assert observed[-1].sum() == 0 and expected[-1].sum() < 1e-9  # the black row is never drawn
    keep = expected > 5.0
    chi2 = float((((observed - expected) ** 2)[keep] / expected[keep]).sum())
    dof = int(keep.sum()) - 1
    assert chi2 < dof + 5.0 * math.sqrt(2.0 * dof), (chi2, dof)
    # Each draw reports the pdf and radiance the evaluation gives its direction.
    evaluated = _evaluate(env, np.ascontiguousarray(drawn[:, :3]))
    np.testing.assert_allclose(drawn[:, 3], evaluated[:, 3], rtol=1e-6)
    np.testing.assert_allclose(drawn[:, 4:7], evaluated[:, :3], rtol=1e-12)


def test_the_mapping_is_cycles_equirectangular():
    # Row 0 is the zenith, the image centre looks along +X, +Y sits a quarter width left of it.
    height, width = 8, 16
    pixels = np.zeros((height, width, 3))
    pixels[0, :, 0] = 1.0
    pixels[height // 2, width // 2, 1] = 1.0
    pixels[height // 2, width // 4, 2] = 1.0
    directions = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, -0.01], [0.0, 1.0, -0.01], [-1.0, 0.0, -0.01]])
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    seen = _evaluate(pack_environment(None, EnvironmentMap(pixels)), directions)[:, :3]
    np.testing.assert_array_equal(seen, [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0]])
    # Rotation Z by +90 degrees looks the map up at Rz d: +X's pixel now shows along -Y, +Y's along +X.
    rotated = _evaluate(pack_environment(None, EnvironmentMap(pixels, math.pi / 2)),
                        np.array([[0.0, -1.0, -0.01], [1.0, 0.0, -0.01]]))[:, :3]
    np.testing.assert_array_equal(rotated, [[0, 1, 0], [0, 0, 1]])


def _sphere_mean(pixels):
    solid = _solid_angles(*pixels.shape[:2])
    return (pixels * solid[..., None]).sum(axis=(0, 1)) / (4.0 * math.pi)


def _render(tmp_path, values, samples, seed, max_bounces, *, pixels=None, sky=(0.0, 0.0, 0.0), **kwargs):
    data = scene_dict(str(write_grid(tmp_path, values)), box_matrix(2.0, values.shape[0]), sky=sky,
                      max_bounces=max_bounces, **kwargs)
    if pixels is not None:
        data["version"] = 2
        data["sky"] = {"map": _write_map(tmp_path, pixels), "strength": 1.0}
    scene = build_render_scene(load_scene_file(write_scene(tmp_path, data)))
    return scene, render_path_traced(scene, samples, seed, max_bounces).rgba


def test_thin_white_medium_scatters_the_maps_mean(tmp_path):
    # Single scattering, isotropic, albedo 1, a homogeneous box of optical depth 0.02 seen
    # straight down, where the map is black: the pixel is (1 - T) x the map's mean over
    # the sphere x the shadow rays' transmittance, which lies in [exp(-tau_max), 1]. The
    # map-sampled and phase-sampled escapes must add up to exactly that.
    pixels = _test_map()
    values = np.ones((8, 8, 8), np.float32)
    camera = orthographic_camera_down((0.0, 0.0, 5.0), 1.0, resolution=(8, 8))
    density = 0.01  # optical depth 0.02 through the box's 2 units
    _, image = _render(tmp_path, values, 16384, 1, 0, pixels=pixels, density=density, albedo=(1, 1, 1), camera=camera)
    scattered = (1.0 - math.exp(-2.0 * density)) * _sphere_mean(pixels)
    tau_max = density * 2.0 * math.sqrt(3.0)
    per_pixel = image[..., :3].reshape(-1, 3)
    mean = per_pixel.mean(axis=0)
    error = 4.0 * per_pixel.std(axis=0) / math.sqrt(len(per_pixel))
    assert np.all(mean <= scattered + error) and np.all(mean >= scattered * math.exp(-tau_max) - error), \
        (mean, scattered)
    assert np.all(error < 0.05 * scattered)  # tight enough to tell a missing or doubled strategy


def _difference_z(a, b):
    d = (a[..., :3] - b[..., :3]).reshape(-1)
    return abs(d.mean()) / (d.std() / math.sqrt(len(d)))


def test_a_uniform_map_renders_as_the_uniform_sky(tmp_path):
    rng = np.random.default_rng(4)
    values = rng.uniform(0.0, 1.0, (10, 10, 10)).astype(np.float32)
    colour = np.array([0.3, 0.4, 0.6])
    common = dict(density=3.0, albedo=(0.95, 0.9, 0.85), suns=[SUN], phase={"type": "henyey_greenstein", "g": 0.6},
                  camera=perspective_camera((0.0, -4.0, 0.0), resolution=(16, 16)))
    _, uniform = _render(tmp_path, values, 64, 1, 64, sky=tuple(colour), **common)
    flat = np.broadcast_to(colour, (8, 16, 3)).copy()
    _, mapped = _render(tmp_path, values, 64, 2, 64, pixels=flat, **common)
    assert uniform[..., 3].mean() > 0.3
    assert _difference_z(uniform, mapped) < 4.0
    assert abs(mapped[..., :3].mean() / uniform[..., :3].mean() - 1.0) < 0.03


def test_forced_scattering_agrees_with_delta_tracking_under_a_map(tmp_path):
    rng = np.random.default_rng(6)
    values = rng.uniform(0.0, 1.0, (10, 10, 10)).astype(np.float32)
    scene, delta = _render(tmp_path, values, 64, 1, 16, pixels=_test_map(), density=0.5, albedo=(0.9, 0.9, 0.9),
                           camera=perspective_camera((0.0, -4.0, 0.0), resolution=(12, 12)))
    forced = render_path_traced(scene, 64, 2, 16, estimators=np.full((12, 12), FORCED, dtype=np.int8)).rgba
    assert _difference_z(delta, forced) < 4.0


def _map_scene(tmp_path, sky, version=2):
    data = scene_dict(str(write_grid(tmp_path, np.ones((4, 4, 4), np.float32))), box_matrix(1.0, 4))
    data["version"] = version
    data["sky"] = sky
    return write_scene(tmp_path, data)


def _refusal(tmp_path, sky, version=2, max_memory_gib=None):
    with pytest.raises(RpnnError) as caught:
        build_render_scene(load_scene_file(_map_scene(tmp_path, sky, version)), max_memory_gib=max_memory_gib)
    return str(caught.value)


def test_bad_maps_are_refused_with_the_reason(tmp_path):
    good = _write_map(tmp_path, _test_map(8, 4), "good.exr")
    assert "does not exist" in _refusal(tmp_path, {"map": "missing.exr"})
    (tmp_path / "text.exr").write_text("not an image")
    assert "not a readable OpenEXR" in _refusal(tmp_path, {"map": "text.exr"})
    nan = _test_map(8, 4)
    nan[1, 2, 0] = np.nan
    nan[2, 2, 1] = np.inf
    assert "2 pixels with NaN or infinite" in _refusal(tmp_path, {"map": _write_map(tmp_path, nan, "nan.exr")})
    negative = _test_map(8, 4)
    negative[0, 0, 2] = -1.0
    assert "1 pixel with negative" in _refusal(tmp_path, {"map": _write_map(tmp_path, negative, "neg.exr")})
    bright = _test_map(8, 4)
    bright[0, 0] = 5.0
    assert "sky.strength" in _refusal(tmp_path, {"map": _write_map(tmp_path, bright, "bright.exr"), "strength": 1e20})
    assert "over the memory" in _refusal(tmp_path, {"map": good}, max_memory_gib=1e-9)
    assert "need version 2" in str(_format_refusal(tmp_path, {"map": good}, version=1))
    assert "one or the other" in str(_format_refusal(tmp_path, {"map": good, "radiance": [1, 1, 1]}))
    assert "applies to sky.map" in str(_format_refusal(tmp_path, {"radiance": [1, 1, 1], "strength": 2.0}))
    assert "versions 1 to 2" in str(_format_refusal(tmp_path, {}, version=3))
    scene = build_render_scene(load_scene_file(_map_scene(tmp_path, {"map": good, "strength": 2.0})))
    np.testing.assert_allclose(scene.environment.pixels, 2.0 * _test_map(8, 4), rtol=1e-6)


def _format_refusal(tmp_path, sky, version=2):
    import json

    with pytest.raises(RpnnError) as caught:
        parse_scene(json.loads(_map_scene(tmp_path, sky, version).read_text()), tmp_path / "scene.json")
    return caught.value


def test_version_1_files_still_read(tmp_path):
    scene = load_scene_file(_map_scene(tmp_path, {"radiance": [0.1, 0.2, 0.3]}, version=1))
    assert scene.sky_map is None
    np.testing.assert_array_equal(scene.sky_radiance, [0.1, 0.2, 0.3])


def test_the_rpnn_fallbacks_inscattered_light_leaves_the_direct_sky_out(tmp_path):
    # Single scattering only: all that reaches x is the sky's uncollided light, which the
    # RPNN renderer path-traces apart, so its fallback's L_i must be exactly zero there.
    from rpnn.phase import henyey_greenstein
    from rpnn.tracing.inscatter import estimate_inscattered

    scene, _ = _render(tmp_path, np.ones((8, 8, 8), np.float32), 1, 0, 0, pixels=_test_map(), density=2.0)
    points = np.zeros((5, 3))
    directions = np.tile([0.0, 0.0, -1.0], (5, 1))
    phases = np.tile(henyey_greenstein(0.5), (5, 1))
    kept = estimate_inscattered(scene, points, directions, phases, 0, relative_half_width=None, max_samples=64)
    left_out = estimate_inscattered(scene, points, directions, phases, 0, relative_half_width=None, max_samples=64,
                                    direct_sky=False)
    assert np.all(kept.mean > 0.0) and np.all(left_out.mean == 0.0)


def test_the_cli_renders_a_map_and_never_overwrites_it(tmp_path, capsys):
    from rpnn.cli import main
    from rpnn.image_io import read_exr

    scene = _map_scene(tmp_path, {"map": _write_map(tmp_path, _test_map(16, 8)), "strength": 0.5})
    before = (tmp_path / "sky.exr").read_bytes()
    assert main(["render", str(scene), "-o", str(tmp_path / "sky.exr"), "--progress", "none"]) == 2
    assert "is the sky map" in capsys.readouterr().err
    assert (tmp_path / "sky.exr").read_bytes() == before
    assert main(["render", str(scene), "-o", str(tmp_path / "out.exr"), "--samples", "2", "--progress", "none"]) == 0
    image = read_exr(tmp_path / "out.exr")
    assert np.isfinite(image).all() and image[..., :3].max() > 0.0


def test_the_painted_sky_keeps_its_sun_power_at_any_width():
    # Benchmarks bake it at several widths; its sun must light the cloud the same.
    from rpnn.environment import painted_sky

    def sun_irradiance(width):
        pixels = painted_sky(width)
        height = width // 2
        solid_angle = (2 * np.pi / width) * (np.pi / height) * np.sin((np.arange(height) + 0.5) / height * np.pi)
        bright = pixels[..., 0] > 10.0  # the sun; sky and painted clouds stay below 1.3
        return float((pixels[..., 0] * solid_angle[:, None])[bright].sum())

    expected = sun_irradiance(64)
    assert expected > 0.3
    for width in (128, 256, 512):
        assert sun_irradiance(width) == pytest.approx(expected, rel=0.01)
