"""Cycles agreement: the same scene file rendered by Cycles (bpy, CPU) and by our path
tracer agrees in mean and per pixel within the renderers' own noise."""

import numpy as np
import pytest

from rpnn.bench.chart import CYCLES_MAX_BOUNCES
from rpnn.bench.generalization import case_scene
from rpnn.cycles.fine_grid import refined_for_cycles
from rpnn.cycles.runner import render_with_cycles
from rpnn.image_io import read_exr
from rpnn.render import render_path_traced
from rpnn.scene.build import build_render_scene
from rpnn.scene.format import load_scene_file
from rpnn.volume.procedural import CloudShape, cumulus
from scenes import perspective_camera, scene_dict, write_grid, write_scene

SAMPLES = 128
N = 24


def _grid_matrix(scale):
    h = scale / N
    o = -0.5 * scale
    return [[h, 0, 0, o], [0, h, 0, o], [0, 0, h, o], [0, 0, 0, 1]]


def _object(scale, voxel):
    """object_to_world whose product with the VDB's own transform (voxel size) is
    _grid_matrix(scale)."""
    s = scale / N / voxel
    o = -0.5 * scale
    return [[s, 0, 0, o], [0, s, 0, o], [0, 0, s, o], [0, 0, 0, 1]]


SCENES = {
    # HG, world-space density, sun with a finite disc, coloured sky and albedo.
    "hg_world": dict(density=6.0, space="world", albedo=(0.95, 0.85, 0.7),
                     phase={"type": "henyey_greenstein", "g": 0.6},
                     suns=[{"direction": [0.4, 0.5, -0.77], "irradiance": [2.0, 2.0, 1.8], "angle": 0.05}],
                     sky=(0.1, 0.15, 0.3)),
    # Mie, object-space density on a scaled object, two delta suns (Cycles' Mie MIS is
    # only exact for delta lights, see docs/cycles-reference.md).
    "mie_object_two_suns": dict(density=3.0, space="object", albedo=(0.9, 0.9, 0.9),
                                phase={"type": "mie", "diameter_um": 8.0},
                                suns=[{"direction": [-0.3, 0.8, -0.5], "irradiance": [4.0, 3.2, 2.6], "angle": 0.0},
                                      {"direction": [0.7, 0.1, 0.7], "irradiance": [0.3, 0.4, 0.6], "angle": 0.0}],
                                sky=(0.05, 0.05, 0.08)),
}


def _render_pair(tmp_path, name):
    values = cumulus(CloudShape(resolution=N, noise_octaves=3), seed=3)
    vdb = write_grid(tmp_path, values)  # voxel size 1
    settings = dict(SCENES[name])
    scene = scene_dict(str(vdb), _grid_matrix(2.0), object_to_world=_object(2.0, 1.0),
                       camera=perspective_camera((0.0, -3.2, 0.1), (32, 24), focal_length_mm=60.0),
                       samples=SAMPLES, max_bounces=32, **settings)
    return render_both(load_scene_file(write_scene(tmp_path, scene)), tmp_path)


def render_both(scene_file, tmp_path):
    """Two seeds each of our path tracer and of Cycles on `scene_file` (RGBA arrays)."""
    render_scene = build_render_scene(scene_file)
    ours = [render_path_traced(render_scene, SAMPLES, seed, 32).rgba for seed in (1, 2)]
    cycles = []
    for seed in (1, 2):
        out = tmp_path / f"cycles{seed}.exr"
        render_with_cycles(scene_file, out, SAMPLES, 32, threads=2, seed=seed)
        cycles.append(read_exr(out))
    return ours, cycles


@pytest.mark.parametrize("name", sorted(SCENES))
def test_cycles_and_path_tracer_agree(tmp_path, name):
    ours, cycles = _render_pair(tmp_path, name)
    assert cycles[0].shape == ours[0].shape
    mean_ours = np.mean([o[..., :3].mean() for o in ours])
    mean_cycles = np.mean([c[..., :3].mean() for c in cycles])
    assert mean_ours == pytest.approx(mean_cycles, rel=0.03)
    # Per pixel: E|O - C|^2 = var_O + var_C if unbiased; each renderer's variance is
    # measured from its own two seeds (E|O1 - O2|^2 = 2 var_O).
    cross = np.mean([(o[..., :3] - c[..., :3]) ** 2 for o in ours for c in cycles])
    noise = 0.5 * (np.mean((ours[0][..., :3] - ours[1][..., :3]) ** 2)
                   + np.mean((cycles[0][..., :3] - cycles[1][..., :3]) ** 2))
    assert cross <= 1.25 * noise, (cross, noise)
    # The cloud is really in view and stands out from the sky: not agreement on an
    # empty image.
    covered = ours[0][..., 3] > 0.5
    assert covered.mean() > 0.2
    sky = float(np.mean(SCENES[name]["sky"]))
    assert abs(float(ours[0][covered][:, :3].mean()) - sky) > 0.1 * sky


def test_cycles_agrees_on_dense_coarse_voxels_once_its_copy_is_refined(tmp_path):
    """Cycles reads optically thick voxels brighter than their trilinear field
    (docs/cycles-reference.md); the benchmarks hand it the same field on finer voxels.
    The 512² chart's held-out cloud (300 mean free paths), white, g 0.857, at 48²."""
    data = case_scene(0, tmp_path, 48, 1.0, {"type": "henyey_greenstein", "g": 0.857}, 300.0)
    data["render"]["max_bounces"] = CYCLES_MAX_BOUNCES  # Cycles cuts paths there
    scene_file = load_scene_file(write_scene(tmp_path, data))
    grids = refined_for_cycles(scene_file, tmp_path / "fine")
    assert grids.refinements == [2]  # 10.9 -> 2.7 mean free paths across the densest voxel
    scene = build_render_scene(scene_file)
    ours = np.mean([render_path_traced(scene, 128, seed, CYCLES_MAX_BOUNCES).rgba[..., :3].mean() for seed in (1, 2)])
    ratio = {}
    for label, scene_for_cycles in (("coarse", scene_file), ("refined", grids.scene)):
        means = []
        for seed in (1, 2):  # two seeds: a white cloud's Cycles mean at this size varies by a few percent
            render_with_cycles(scene_for_cycles, tmp_path / f"{label}.exr", 128, CYCLES_MAX_BOUNCES, threads=2,
                               seed=seed)
            means.append(read_exr(tmp_path / f"{label}.exr")[..., :3].mean())
        ratio[label] = ours / np.mean(means)
    # Measured: 0.89 on the original grid (the bias this works around), 0.998 refined.
    assert ratio["coarse"] < 0.93 and abs(ratio["refined"] - 1.0) < 0.05, ratio
