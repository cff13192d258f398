"""Rendering: determinism, camera framing, EXR output."""

import math

import numba
import numpy as np
import pytest

from rpnn.camera import Camera, generate_ray
from rpnn.image_io import read_exr, write_exr
from rpnn.render import render_path_traced
from rpnn.scene.build import build_render_scene, object_space_density_factor
from rpnn.scene.format import load_scene_file
from rpnn.tracing import integrator
from rpnn.tracing.image import DELTA_TRACKED, FORCED, SKIPPED, render_samples
from scenes import box_matrix, perspective_camera, scene_dict, write_grid, write_scene


@pytest.fixture
def scene(tmp_path):
    values = np.random.default_rng(0).uniform(0, 1, (8, 8, 8)).astype(np.float32)
    path = write_scene(tmp_path, scene_dict(str(write_grid(tmp_path, values)), box_matrix(2.0, 8), density=3.0,
                                            suns=[{"direction": [0, 0, -1], "irradiance": [2, 2, 2], "angle": 0.02}],
                                            sky=(0.1, 0.1, 0.1),
                                            camera=perspective_camera((0, -4, 0), (16, 16), focal_length_mm=25.0)))
    return build_render_scene(load_scene_file(path))


def test_same_seed_same_image_whatever_the_batching(scene):
    a = render_path_traced(scene, 6, 5, 32).rgba
    b = render_path_traced(scene, 6, 5, 32, batch=4).rgba
    c = render_path_traced(scene, 6, 6, 32).rgba
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-3


def test_same_seed_same_image_whatever_the_thread_count(scene):
    previous = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = render_path_traced(scene, 4, 5, 32).rgba
        numba.set_num_threads(2)
        two = render_path_traced(scene, 4, 5, 32).rgba
    finally:
        numba.set_num_threads(previous)
    np.testing.assert_array_equal(one, two)


@pytest.mark.parametrize("n", [1, 2, 97, 1000, 12288, 16384, 2 * 7919])
def test_spread_order_visits_every_pixel_once_and_splits_the_image_evenly(n):
    order = np.arange(n) * integrator.spread_stride(n) % n
    np.testing.assert_array_equal(np.sort(order), np.arange(n))
    if n >= 1000:  # a static split over 2 or 8 threads gives each about half of the top rows
        for threads in (2, 8):
            for part in np.array_split(order, threads):
                assert abs(np.mean(part < n // 2) - 0.5) < 0.03


def test_skipped_pixels_are_neither_traced_nor_counted_and_codes_are_checked(scene, tmp_path):
    codes = np.full((16, 16), DELTA_TRACKED, dtype=np.int8)
    codes[:, :5] = SKIPPED
    result = render_path_traced(scene, 4, 1, 8, estimators=codes)
    assert result.paths == 4 * 16 * 11
    assert not result.rgba[:, :5].any() and result.rgba[:, 5:, 3].any()
    np.testing.assert_array_equal(result.rgba[:, 5:], render_path_traced(scene, 4, 1, 8).rgba[:, 5:])
    with pytest.raises(ValueError, match="int8 codes"):
        render_path_traced(scene, 1, 1, 8, estimators=codes.astype(bool))  # a bool mask would read as codes 0 / 1
    values = np.random.default_rng(0).uniform(0, 1, (8, 8, 8)).astype(np.float32)
    data = scene_dict(str(write_grid(tmp_path, values)), box_matrix(2.0, 8), density=3.0,
                      camera=perspective_camera((0, -4, 0), (16, 16), focal_length_mm=25.0))
    data["volumes"].append(dict(data["volumes"][0], name="second"))
    two = build_render_scene(load_scene_file(write_scene(tmp_path, data)))
    with pytest.raises(ValueError, match="one volume"):
        render_path_traced(two, 1, 1, 8, estimators=np.full((16, 16), FORCED, dtype=np.int8))


def test_several_samples_per_pass_take_consecutive_sample_indices(scene):
    # Pass [s, s + 1) with `times` m traces samples [s m, (s + 1) m) of every pixel: the
    # RPNN renderer's path-traced samples reuse the path tracer's streams, never a sample twice.
    args, cam = scene.kernel_arguments(), scene.camera.packed()
    delta_tracked = np.full((16, 16), DELTA_TRACKED, dtype=np.int8)
    for m in (1, 2, 3):
        several = np.zeros((16, 16, 4))
        render_samples(*args, cam, 5, 2, 3, m, delta_tracked, 32, several)
        one_each = np.zeros((16, 16, 4))
        render_samples(*args, cam, 5, 2 * m, 3 * m, 1, delta_tracked, 32, one_each)
        np.testing.assert_array_equal(several, one_each)
    assert several[..., 3].max() > 1.0  # a pixel with several samples in the pass counted them all


def test_a_render_continued_from_its_first_samples_equals_the_full_render(scene):
    first = render_path_traced(scene, 2, 5, 32)
    continued = render_path_traced(scene, 6, 5, 32, previous=(first.rgba, 2))
    np.testing.assert_allclose(continued.rgba, render_path_traced(scene, 6, 5, 32).rgba, rtol=1e-5, atol=1e-6)
    assert continued.paths == 4 * 16 * 16  # only the missing samples were traced
    with pytest.raises(ValueError, match="cannot continue"):
        render_path_traced(scene, 6, 5, 32, previous=(first.rgba[:8], 2))


def test_alpha_is_one_minus_camera_transmittance(scene):
    image = render_path_traced(scene, 64, 0, 8).rgba
    assert image[0, 0, 3] == 0.0  # corner ray misses the box
    assert 0.5 < image[8, 8, 3] <= 1.0


def _camera(**kwargs):
    return Camera(camera_to_world=np.eye(4), projection="perspective", width=kwargs.pop("width", 200),
                  height=kwargs.pop("height", 100), **kwargs)


def test_view_plane_follows_blender_sensor_fit_and_shift():
    # Landscape, auto fit: the sensor width spans the image width.
    xmin, xmax, ymin, ymax = _camera().view_plane()
    assert (xmax - xmin) == pytest.approx(36.0 / 50.0)
    assert (ymax - ymin) == pytest.approx(18.0 / 50.0)
    # Portrait, auto fit: the sensor *width* spans the larger (vertical) dimension.
    xmin, xmax, ymin, ymax = _camera(width=100, height=200).view_plane()
    assert (ymax - ymin) == pytest.approx(36.0 / 50.0)
    # Vertical fit uses the sensor height; shift is in units of the fitted dimension.
    xmin, xmax, ymin, ymax = _camera(sensor_fit="vertical", shift=(0.5, 0.0)).view_plane()
    assert (ymax - ymin) == pytest.approx(24.0 / 50.0)
    assert 0.5 * (xmin + xmax) == pytest.approx(0.5 * 24.0 / 50.0 * 1.0)
    # Orthographic: ortho_scale spans the fitted dimension, in scene units.
    ortho = Camera(np.eye(4), "orthographic", 200, 100, ortho_scale=4.0).view_plane()
    assert ortho == pytest.approx((-2.0, 2.0, -1.0, 1.0))
    # Pixel aspect scales the vertical extent.
    xmin, xmax, ymin, ymax = _camera(pixel_aspect=(1.0, 2.0)).view_plane()
    assert (ymax - ymin) == pytest.approx(36.0 / 50.0)


def test_rays_look_down_minus_z_with_row_zero_at_the_top():
    cam = _camera(width=2, height=2).packed()
    _, _, _, dx, dy, dz = generate_ray(cam, 0, 0, 0.5, 0.5)
    assert dz < 0 and dx < 0 and dy > 0  # top-left pixel
    _, _, _, dx, dy, dz = generate_ray(cam, 1, 1, 0.0, 0.0)
    assert (dx, dy, dz) == pytest.approx((0.0, 0.0, -1.0))


def test_object_space_density_follows_cycles():
    assert object_space_density_factor(np.diag([2.0, 2.0, 2.0, 1.0])) == pytest.approx(0.5)
    # Non-uniform scale: 1 / |M (1,1,1)/sqrt(3)|, Cycles' object_volume_density.
    assert object_space_density_factor(np.diag([1.0, 2.0, 3.0, 1.0])) == pytest.approx(1 / math.sqrt(14 / 3))


def test_exr_round_trip_and_atomic_overwrite(tmp_path):
    image = np.random.default_rng(0).uniform(0, 5, (7, 9, 4)).astype(np.float32)
    path = tmp_path / "a.exr"
    write_exr(path, image)
    np.testing.assert_array_equal(read_exr(path), image)
    with pytest.raises(ValueError):
        write_exr(path, image[..., :3])
    np.testing.assert_array_equal(read_exr(path), image)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.exr"]
