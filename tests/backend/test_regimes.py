"""Regimes where methods fail: both renderers stay finite, agree on the camera rays' transmittance,
and warn where accuracy is poor."""

import numpy as np
import pytest

from rpnn.bench.scenes import hard_edged_box
from rpnn.render import render_path_traced
from rpnn.neural.catalogue import load_for_scene
from rpnn.neural.renderer import fallback_warnings, render_rpnn
from rpnn.scene.build import build_render_scene
from rpnn.scene.format import load_scene_file
from rpnn.volume.procedural import CloudShape, cumulus
from scenes import box_matrix, perspective_camera, scene_dict, write_grid, write_scene

SUN = [{"direction": [0.3, 0.5, -0.8], "irradiance": [3.0] * 3}]
CASES = {
    "very dense": (dict(density=2000.0, suns=SUN), "mean free paths"),
    "very thin": (dict(density=0.01, suns=SUN), "mean free paths"),
    "zero density": (dict(density=0.0, suns=SUN), "mean free paths"),
    "sun below the cloud": (dict(density=40.0, suns=[{"direction": [0, 0, 1], "irradiance": [3.0] * 3}]), None),
    "sun along the view (gamma = 0)": (dict(density=40.0, suns=[{"direction": [0, -1, 0], "irradiance": [3.0] * 3}]),
                                       "backlit"),
    "camera inside the cloud": (dict(density=40.0, suns=SUN,
                                     camera=perspective_camera((0, 0, -0.2), (12, 9))), None),
    # The camera looks along +Y: a sun travelling along +Y shines from behind it (gamma = pi).
    "sun behind the camera": (dict(density=40.0, suns=[{"direction": [0, 1, 0], "irradiance": [3.0] * 3}]), None),
    "hard-edged box": (dict(density=40.0, suns=SUN, grid="box"), "solid shape"),
    "grid values above 1": (dict(density=40.0 / 4.0, suns=SUN, grid="scaled"), "training distribution"),
    "very large grid": (dict(density=40.0, suns=SUN, grid="large"), None),
}
GRIDS = {
    "cloud": lambda: cumulus(CloudShape(resolution=24, noise_octaves=2), seed=2),
    "box": lambda: hard_edged_box(24),
    "scaled": lambda: 4.0 * cumulus(CloudShape(resolution=24, noise_octaves=2), seed=2),
    "large": lambda: cumulus(CloudShape(resolution=256, noise_octaves=2, blobs=6), seed=2),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_both_renderers_stay_finite(tmp_path, name):
    settings, warning = CASES[name]
    kwargs = dict(albedo=(0.99,) * 3, phase={"type": "henyey_greenstein", "g": 0.857},
                  camera=perspective_camera((0, -4, 0), (12, 9)))
    kwargs.update(settings)
    values = GRIDS[kwargs.pop("grid", "cloud")]()
    scene_file = load_scene_file(write_scene(tmp_path, scene_dict(str(write_grid(tmp_path, values)),
                                                                 box_matrix(2.0, len(values)), **kwargs)))
    scene = build_render_scene(scene_file)
    path_traced = render_path_traced(scene, 4, 0, 256).rgba
    model, _, warnings = load_for_scene(None, scene_file, scene)
    result = render_rpnn(scene, model, 2, 0)
    rpnn = result.rgba
    warnings += fallback_warnings(result)
    assert np.isfinite(path_traced).all() and np.isfinite(rpnn).all()
    assert (path_traced >= 0).all() and (rpnn >= 0).all()
    if settings["density"] == 0.0:
        assert not path_traced.any() and not rpnn.any()
    # Alpha is 1 - the camera ray's transmittance, one binary estimate per camera sample:
    # the RPNN's (2 spp x 8 direct samples) agrees with the path tracer's (64 spp, no
    # scattering needed) within 4 standard deviations of the image means.
    transmitted = 1.0 - render_path_traced(scene, 64, 1, 0).rgba[..., 3]
    alpha = 1.0 - transmitted.mean()
    sigma = np.sqrt(alpha * (1.0 - alpha) / transmitted.size * (1.0 / 64 + 1.0 / (2 * 8)))
    assert abs(rpnn[..., 3].mean() - alpha) <= 4.0 * sigma + 1e-6
    if warning is None:
        assert warnings == []
    else:
        assert any(warning in w for w in warnings)
