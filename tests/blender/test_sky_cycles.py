"""Cycles agreement under environment maps: a painted HDRI and a baked Sky Texture
(multiple scattering, sun disc in the map), the same scene file rendered by Cycles
(Environment Texture world, rpnn.cycles) and by our path tracer."""

import numpy as np
import pytest

from blender_run import run_blender
from rpnn.environment import painted_sky
from rpnn.image_io import write_exr
from rpnn.scene.format import load_scene_file
from rpnn.volume.procedural import CloudShape, cumulus
from scenes import perspective_camera, scene_dict, write_grid, write_scene
from test_addon import EXPORT
from test_cycles_agreement import N, SAMPLES, _grid_matrix, _object, render_both


def _bake_sky_texture(tmp_path):
    result = run_blender(EXPORT + f"""
        import math, os
        from rpnn_addon.export.world import export_world
        world = bpy.data.worlds.new("sky")
        world.use_nodes = True
        tree = world.node_tree
        sky = tree.nodes.new("ShaderNodeTexSky")
        sky.sky_type = "MULTIPLE_SCATTERING"
        sky.sun_disc = True
        sky.sun_elevation = math.radians(35.0)
        sky.sun_rotation = math.radians(60.0)
        tree.links.new(sky.outputs["Color"], tree.nodes["Background"].inputs["Color"])
        report(map=export_world(world, {str(tmp_path)!r}, [], 64).map)
    """, tmp_path)
    return result["map"]


def _scene_with_map(tmp_path, world):
    if world == "hdri":
        pixels = painted_sky()
        write_exr(tmp_path / "painted.exr", np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,))], -1))
        sky = {"map": "painted.exr", "strength": 1.5, "rotation": 0.4}
    else:
        sky = {"map": _bake_sky_texture(tmp_path), "strength": 0.5}
    values = cumulus(CloudShape(resolution=N, noise_octaves=3), seed=3)
    data = scene_dict(str(write_grid(tmp_path, values)), _grid_matrix(2.0), object_to_world=_object(2.0, 1.0),
                      density=5.0, space="world", albedo=(0.95, 0.9, 0.85),
                      phase={"type": "henyey_greenstein", "g": 0.6},
                      camera=perspective_camera((0.0, -3.2, 0.3), (32, 24), focal_length_mm=40.0),
                      samples=SAMPLES, max_bounces=32)
    data["version"] = 2
    data["sky"] = sky
    return load_scene_file(write_scene(tmp_path, data))


@pytest.mark.parametrize("world", ["hdri", "sky_texture"])
def test_cycles_and_path_tracer_agree_under_a_map(tmp_path, world):
    ours, cycles = render_both(_scene_with_map(tmp_path, world), tmp_path)
    cloud = ours[0][..., 3] > 0.5
    background = (ours[0][..., 3] == 0.0) & (ours[1][..., 3] == 0.0)
    assert cloud.mean() > 0.1 and background.mean() > 0.1
    # The background seen around the cloud is the map itself (noisy only where a pixel
    # straddles map pixels): mapping and rotation agree.
    mismatch = np.abs(ours[0][background][:, :3] - cycles[0][background][:, :3]) / cycles[0][background][:, :3]
    assert np.median(mismatch) < 0.01, np.median(mismatch)
    mean_ours = np.mean([o[..., :3][cloud].mean() for o in ours])
    mean_cycles = np.mean([c[..., :3][cloud].mean() for c in cycles])
    assert mean_ours == pytest.approx(mean_cycles, rel=0.03)
    cross = np.mean([(o[..., :3] - c[..., :3]) ** 2 for o in ours for c in cycles])
    noise = 0.5 * (np.mean((ours[0][..., :3] - ours[1][..., :3]) ** 2)
                   + np.mean((cycles[0][..., :3] - cycles[1][..., :3]) ** 2))
    assert cross <= 1.25 * noise, (cross, noise)
