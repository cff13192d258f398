"""Several volume objects in one scene with the RPNN: the descriptor reads their total
density, two clouds render as the path tracer does, different materials are refused."""

import numpy as np
import pytest
import torch

from rpnn.errors import RpnnError
from rpnn.neural.catalogue import load_for_scene, select_model
from rpnn.neural.descriptor import DescriptorConfig, compute_descriptor
from rpnn.neural.domain import cloud_size_mfp
from rpnn.neural.model_io import load_model
from rpnn.neural.renderer import render_rpnn
from rpnn.phase import henyey_greenstein
from rpnn.render import render_path_traced
from rpnn.scene.build import build_render_scene
from rpnn.scene.format import load_scene_file
from rpnn.volume.grid import Medium
from rpnn.volume.procedural import CloudShape, cumulus
from scenes import box_matrix, perspective_camera, scene_dict, write_grid, write_scene

SUN = {"direction": [0.3, 0.6, -0.74], "irradiance": [3.0, 3.0, 3.0], "angle": 0.0}
HG = {"type": "henyey_greenstein", "g": 0.857}


def _medium(values: np.ndarray, extinction: float, name: str = "m") -> Medium:
    n = values.shape[0]
    return Medium(name, torch.from_numpy(values), np.zeros(3, dtype=np.int64), np.array(box_matrix(2.0, n)),
                  extinction, np.full(3, 0.99), henyey_greenstein(0.857))


@pytest.mark.parametrize("use_torch", [False, True])
def test_the_descriptor_reads_the_summed_extinction_of_overlapping_volumes(use_torch):
    # One cloud cut in two overlapping volumes, the second at half the extinction and
    # twice the grid values: the same extinction everywhere, so the same descriptor.
    values = cumulus(CloudShape(resolution=24, noise_octaves=3), seed=2)
    left = np.zeros_like(values)
    left[:12] = values[:12]
    whole = _medium(values, 40.0)
    parts = [_medium(left, 40.0, "left"), _medium(2.0 * (values - left), 20.0, "right")]
    rng = np.random.default_rng(3)
    points = torch.from_numpy(rng.uniform(-0.6, 0.6, (64, 3)))
    views = torch.from_numpy(rng.normal(size=(64, 3)))
    views /= views.norm(dim=1, keepdim=True)
    light = torch.tensor([[0.3, -0.5, 0.81]]).double()
    light /= light.norm()
    config = DescriptorConfig(levels=4)
    expected = compute_descriptor(whole, points, views, light, config, use_torch=use_torch).densities
    got = compute_descriptor(parts, points, views, light, config, use_torch=use_torch).densities
    assert float(expected.amax()) > 0.5
    torch.testing.assert_close(got, expected, atol=2e-6, rtol=1e-5)
    alone = compute_descriptor(parts[:1], points, views, light, config, use_torch=use_torch).densities
    assert float((expected - alone).abs().amax()) > 0.1  # the second volume counts


def _two_clouds(tmp_path, right_albedo=0.99, right_density=40.0):
    """Two cumulus clouds side by side (x = -1.1 and 1.1), framed by one camera."""
    volumes = []
    for name, seed, x, density, albedo in (("left cloud", 5, -1.1, 40.0, 0.99),
                                           ("right cloud", 6, 1.1, right_density, right_albedo)):
        values = cumulus(CloudShape(resolution=32, noise_octaves=3), seed=seed)
        vdb = write_grid(tmp_path, values, f"{seed}.vdb")
        data = scene_dict(str(vdb), box_matrix(2.0, 32, center=(x, 0.0, 0.0)), density=density,
                          albedo=(albedo,) * 3, phase=HG, suns=[SUN],
                          camera=perspective_camera((0.0, -6.0, 0.0), (32, 16), focal_length_mm=50.0))
        volumes.append(dict(data["volumes"][0], name=name))
    data["volumes"] = volumes
    scene_file = load_scene_file(write_scene(tmp_path, data))
    return scene_file, build_render_scene(scene_file)


def test_two_clouds_render_as_the_path_tracer_does(tmp_path):
    scene_file, scene = _two_clouds(tmp_path)
    model, path, warnings = load_for_scene(None, scene_file, scene)
    assert warnings == [] and path == select_model(cloud_size_mfp(scene))
    result = render_rpnn(scene, model, 16, 1)
    rpnn = result.rgba
    reference = render_path_traced(scene, 512, 2, 256).rgba
    assert np.isfinite(rpnn).all() and result.fallback_fraction < 0.05
    # As test_render_rpnn's shipped-model test: 10% is the model's bias there and 4 sigma
    # of the seeds' spread; each cloud on its own half of the image.
    for half in (slice(0, 16), slice(16, 32)):
        assert reference[:, half, 3].mean() > 0.1
        assert rpnn[:, half, :3].mean() == pytest.approx(reference[:, half, :3].mean(), rel=0.10)


def test_volumes_of_different_materials_are_refused_by_name(tmp_path):
    scene_file, scene = _two_clouds(tmp_path, right_albedo=0.9)
    model = load_model(select_model(cloud_size_mfp(scene)))
    for refuse in (lambda: load_for_scene(None, scene_file, scene), lambda: render_rpnn(scene, model, 1, 0)):
        with pytest.raises(RpnnError, match=r"'left cloud' \(albedo \[0.99, 0.99, 0.99\].*'right cloud' "
                                            r"\(albedo \[0.9, 0.9, 0.9\]") as info:
            refuse()
        assert "--method path_trace" in str(info.value)


def test_several_volumes_are_sized_by_the_largest_in_mean_free_paths(tmp_path):
    _, scene = _two_clouds(tmp_path, right_density=100.0)
    box_lo, box_hi = scene.media[1].world_bounds()
    assert cloud_size_mfp(scene) == pytest.approx(float(np.max(box_hi - box_lo)) * 100.0)
