"""Out-of-distribution detection (rpnn.neural.ood) and the RPNN's path-traced fallback."""

import json

import numpy as np
import pytest
import torch

from rpnn.cli import main
from rpnn.image_io import read_channel, read_exr
from rpnn.neural.model_io import load_model, save_model
from rpnn.neural.ood import SCORE_BLOCK, fit_distribution
from rpnn.render import render_path_traced
from rpnn.neural.catalogue import MODELS, load_for_scene
from rpnn.neural.renderer import render_rpnn
from rpnn.scene.build import build_render_scene
from rpnn.scene.format import load_scene_file
from rpnn.volume.procedural import CloudShape, cumulus
from scenes import box_matrix, perspective_camera, scene_dict, write_grid, write_scene

SUN = {"direction": [0.3, 0.6, -0.74], "irradiance": [3.0, 3.0, 3.0], "angle": 0.0}


def _scene(tmp_path, values_scale=1.0, density=40.0):
    tmp_path.mkdir(parents=True, exist_ok=True)
    values = cumulus(CloudShape(resolution=32, noise_octaves=3), seed=5) * values_scale
    path = write_scene(tmp_path, scene_dict(
        str(write_grid(tmp_path, values)), box_matrix(2.0, 32), density=density, albedo=(0.99,) * 3,
        phase={"type": "henyey_greenstein", "g": 0.857}, suns=[SUN],
        camera=perspective_camera((0, -4.5, 0), (24, 18), focal_length_mm=80.0)))
    scene_file = load_scene_file(path)
    return path, scene_file, build_render_scene(scene_file)


def _correlated(n, generator, dims=40):
    """Descriptors on a low-dimensional subspace plus a little noise."""
    mixing = torch.randn(4, dims, generator=torch.Generator().manual_seed(1))
    return (torch.randn(n, 4, generator=generator) @ mixing + 0.05 * torch.randn(n, dims, generator=generator)
            ).reshape(n, 2, dims // 2)


def test_held_out_descriptors_pass_and_novel_ones_are_flagged():
    generator = torch.Generator().manual_seed(0)
    distribution = fit_distribution(_correlated(20_000, generator), components=4)
    fresh = _correlated(20_000, generator)
    flagged = distribution.outside(fresh).float().mean()
    assert flagged < 0.003  # the threshold is the 99.9% quantile of held-out scores
    assert distribution.outside(5.0 * fresh).float().mean() > 0.9  # far out along the components
    # In range along the components but off the training subspace: the residual term.
    off_subspace = fresh + 0.5 * torch.randn(fresh.shape, generator=generator)
    assert distribution.outside(off_subspace).float().mean() > 0.9


def test_score_is_the_mahalanobis_distance_plus_the_normalised_projection_residual():
    distribution = load_model(MODELS / "rpnn-k6-w64.safetensors").distribution
    generator = torch.Generator().manual_seed(3)
    n = SCORE_BLOCK + 150  # scores are computed in blocks: cross two block boundaries
    far = torch.rand(n, 6 * 225, generator=generator, dtype=torch.float64)
    # In distribution: training-like spread along the components, a residual of the
    # training's size, where |centred|^2 - |coordinates|^2 cancels the most.
    along = (torch.randn(n, distribution.basis.shape[1], generator=generator, dtype=torch.float64)
             * distribution.variance.double().sqrt()) @ distribution.basis.double().T
    off = torch.randn(n, 6 * 225, generator=generator, dtype=torch.float64)
    off *= (distribution.residual_scale.double() / (6 * 225)).sqrt()
    near = distribution.mean.double() + along + off
    probe = torch.cat([far, near]).reshape(2 * n, 6, 225)
    centred = probe.reshape(2 * n, -1) - distribution.mean.double()
    basis = distribution.basis.double()
    coordinates = centred @ basis
    residual = centred - coordinates @ basis.T
    expected = ((coordinates ** 2 / distribution.variance.double()).sum(dim=1)
                + (residual ** 2).sum(dim=1) / distribution.residual_scale.double())
    torch.testing.assert_close(distribution.score(probe.float()).double(), expected, rtol=1e-4, atol=0.0)


def test_distribution_round_trips_through_the_model_file(tmp_path):
    model = load_model(MODELS / "rpnn-k5-w64.safetensors")
    assert model.distribution is not None
    save_model(tmp_path / "copy.safetensors", model)
    copy = load_model(tmp_path / "copy.safetensors")
    probe = torch.rand(64, 5, 225)
    torch.testing.assert_close(copy.distribution.score(probe), model.distribution.score(probe))
    assert json.loads((tmp_path / "copy.json").read_text())["info"]["ood"]["validation_flagged_fraction"] < 0.002


@pytest.mark.parametrize("explicit_bounces", [0, 1])
def test_fallback_for_every_sample_is_the_path_tracer(tmp_path, explicit_bounces):
    # A threshold below every score sends every sample to the path tracer: the image
    # is then albedo x (direct sun + path-traced L_i), an unbiased full estimate; with
    # an explicit bounce, the first two orders plus the L_i path-traced one bounce on.
    _, scene_file, scene = _scene(tmp_path)
    model, _, _ = load_for_scene(None, scene_file, scene)
    model.distribution.threshold = torch.tensor(-1.0)
    fallback = render_rpnn(scene, model, 64, 1, fallback_paths=2, direct_samples=1,
                           explicit_bounces=explicit_bounces)
    reference = render_path_traced(scene, 512, 2, 256).rgba
    alpha = fallback.rgba[..., 3]
    assert fallback.fallback_fraction == 1.0  # of the network's queries, however many bounces escaped
    if explicit_bounces == 0:  # every hit fell back
        np.testing.assert_allclose(fallback.fallback, alpha, atol=1e-6)
    else:  # every bounce that collided fell back; in this thick cloud most do
        assert np.all(fallback.fallback <= alpha + 1e-6) and fallback.fallback.sum() > 0.7 * alpha.sum()
    assert fallback.rgba[..., :3].mean() == pytest.approx(reference[..., :3].mean(), rel=0.04)
    # The path-traced L_i carries the multiple scattering: well above the orders traced explicitly.
    explicit = render_path_traced(scene, 256, 3, explicit_bounces).rgba
    assert fallback.rgba[..., :3].mean() > 3.0 * explicit[..., :3].mean()


def test_densities_beyond_training_fall_back_and_in_range_clouds_do_not(tmp_path):
    _, scene_file, scene = _scene(tmp_path / "a")
    model, _, _ = load_for_scene(None, scene_file, scene)
    in_range = render_rpnn(scene, model, 4, 1)
    assert in_range.fallback_fraction < 0.01
    # Grid values up to 3 (training grids stop at 1), same optical size: out of distribution.
    _, scene_file, scene = _scene(tmp_path / "b", values_scale=3.0, density=40.0 / 3.0)
    model, _, _ = load_for_scene(None, scene_file, scene)
    scaled = render_rpnn(scene, model, 4, 1)
    assert scaled.fallback_fraction > 0.5


def test_cli_reports_the_fallback_and_writes_its_channel(tmp_path, capsys):
    path, _, _ = _scene(tmp_path, values_scale=3.0, density=40.0 / 3.0)
    out = tmp_path / "rpnn.exr"
    assert main(["render", str(path), "-o", str(out), "--method", "rpnn", "--samples", "2", "--progress", "none"]) == 0
    captured = capsys.readouterr()
    fraction = json.loads(captured.out.strip().splitlines()[-1])["fallback_fraction"]
    assert fraction > 0.5 and "path-traced (EXR channel 'fallback')" in captured.err
    channel = read_channel(out, "fallback")
    image = read_exr(out)
    assert channel.shape == image.shape[:2] and 0.0 <= channel.min() and channel.max() <= 1.0
    assert channel[image[..., 3] > 0.9].mean() > 0.5  # where the cloud is, most samples fell back
    assert channel[image[..., 3] == 0.0].max() == 0.0  # nothing falls back where nothing is hit
    off = tmp_path / "off.exr"
    assert main(["render", str(path), "-o", str(off), "--method", "rpnn", "--samples", "2", "--progress", "none",
                 "--fallback-paths", "0"]) == 0
    assert read_channel(off, "fallback").max() == 0.0
