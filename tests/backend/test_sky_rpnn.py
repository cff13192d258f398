"""The RPNN renderer's sky: network queries toward sampled sky directions, weighted by
radiance / pdf (rpnn.neural.renderer), against exact compositions and the path tracer."""

import math

import numpy as np
import pytest

from rpnn.image_io import write_exr
from rpnn.neural.catalogue import load_for_scene
from rpnn.neural.renderer import render_rpnn
from rpnn.render import render_path_traced
from rpnn.scene.build import build_render_scene
from test_environment import _sphere_mean, _test_map
from test_render_rpnn import _constant_model, _scene

BLUE_SKY = (0.3, 0.4, 0.6)


def _map_scene(tmp_path, pixels, **kwargs):
    scene_file, _ = _scene(tmp_path, **kwargs)
    rgba = np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,))], axis=-1)
    write_exr(tmp_path / "sky.exr", rgba)
    scene_file.sky_map = tmp_path / "sky.exr"
    return scene_file, build_render_scene(scene_file)


@pytest.mark.parametrize("sky", ["uniform", "map"])
def test_a_constant_prediction_adds_the_skys_integral(tmp_path, sky):
    # A network predicting L_i = c for every light direction makes the sky's network term
    # albedo x c x the integral of the sky's radiance over the sphere (4 pi x its mean) at
    # every collision: the RPNN image is the path tracer's single scattering plus that.
    c = 0.5
    if sky == "uniform":
        scene_file, scene = _scene(tmp_path, suns=[], sky=BLUE_SKY)
        integral = 4.0 * math.pi * np.array(BLUE_SKY)
    else:
        pixels = _test_map(32, 16)
        scene_file, scene = _map_scene(tmp_path, pixels, suns=[])
        integral = 4.0 * math.pi * _sphere_mean(pixels)
    rpnn = render_rpnn(scene, _constant_model(c), 128, 1, sky_directions=2).rgba
    single = render_path_traced(scene, 1024, 2, 0).rgba
    albedo = scene.media[0].albedo
    expected = single[..., :3].mean(axis=(0, 1)) + albedo * c * integral * single[..., 3].mean()
    np.testing.assert_allclose(rpnn[..., :3].mean(axis=(0, 1)), expected, rtol=0.03)
    assert (albedo * c * integral * single[..., 3].mean() > 0.5 * expected).all()  # the term is most of it


def test_shipped_model_under_a_uniform_sky_agrees_with_the_path_tracer(tmp_path):
    scene_file, scene = _scene(tmp_path, suns=[], sky=BLUE_SKY)
    model, _, warnings = load_for_scene(None, scene_file, scene)
    rpnn = render_rpnn(scene, model, 16, 1).rgba
    reference = render_path_traced(scene, 512, 2, 256).rgba
    cloud = reference[..., 3] > 0.5
    assert np.isfinite(rpnn).all() and cloud.mean() > 0.2
    ratio = rpnn[..., :3][cloud].mean() / reference[..., :3][cloud].mean()
    assert ratio == pytest.approx(1.0, abs=0.10), ratio
