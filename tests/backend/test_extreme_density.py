"""Absurd densities are refused before rendering; the tracker's step cap ends any ray."""

import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from rpnn.errors import RpnnError
from rpnn.scene.build import build_render_scene
from rpnn.scene.format import load_scene_file
from rpnn.tracing.medium import (MAX_TRACKING_STEPS, _reservoir_walk, majorant_depth, sample_free_flight,
                                 tracking_steps, transmittance)
from rpnn.volume.grid import MAX_VOXEL_OPTICAL_THICKNESS, Medium, majorant_grid
from rpnn.phase import henyey_greenstein
from scenes import box_matrix, scene_dict, write_grid, write_scene

RPNN = Path(sys.executable).with_name("rpnn")
SAMPLE_SCENE = Path(__file__).parents[2] / "samples" / "scenes" / "cumulus.json"


@pytest.mark.faults
@pytest.mark.parametrize("value", [1e30, 3e38])
def test_an_absurd_grid_value_is_refused_quickly_naming_volume_value_and_fix(tmp_path, value):
    values = np.zeros((8, 8, 8), np.float32)
    values[3:5, 3:5, 3:5] = value
    scene = write_scene(tmp_path, scene_dict(str(write_grid(tmp_path, values)), box_matrix(2.0, 8), density=1.0))
    started = time.monotonic()
    out = subprocess.run([str(RPNN), "render", str(scene), "-o", str(tmp_path / "out.exr"), "--progress", "none"],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 2, out.stderr
    assert "volume 'cloud'" in out.stderr and f"{value:.3g}" in out.stderr and "fix:" in out.stderr
    assert not (tmp_path / "out.exr").exists()
    assert time.monotonic() - started < 600


def _medium(values: np.ndarray, extinction: float) -> Medium:
    n = values.shape[0]
    return Medium("cloud", torch.from_numpy(values), np.zeros(3, np.int64), np.array(box_matrix(2.0, n)),
                  extinction, np.full(3, 0.9), henyey_greenstein(0.0))


def test_the_refusal_threshold_is_the_optical_thickness_of_a_voxel():
    values = np.ones((8, 8, 8), np.float32)
    voxel = 2.0 / 8
    _medium(values, 0.99 * MAX_VOXEL_OPTICAL_THICKNESS / voxel)  # accepted
    with pytest.raises(RpnnError, match="optical thickness"):
        _medium(values, 1.01 * MAX_VOXEL_OPTICAL_THICKNESS / voxel)


@pytest.mark.faults
def test_the_step_cap_ends_a_ray_through_a_density_spike_as_if_opaque():
    # A spike the volume check would refuse: its majorant makes steps of ~1e-30, which a
    # float distance cannot even advance by, so without the cap the tracker never ends.
    medium = _medium(np.ones((16, 16, 16), np.float32), 1.0)
    values = np.zeros((16, 16, 16), np.float32)
    values[8, 8, 8] = 1e30
    majorant = majorant_grid(values, 8)
    row = medium.packed()
    ray = (-3.0, 0.01, 0.02, 1.0, 0.0, 0.0)  # through the spike's majorant cell, not through the spike
    started = time.monotonic()
    steps, _ = tracking_steps(values, majorant, row, *ray, math.inf, 1, True)
    assert steps == MAX_TRACKING_STEPS + 1
    steps, _ = tracking_steps(values, majorant, row, *ray, math.inf, 1, False)
    assert steps == MAX_TRACKING_STEPS + 1
    tr, _ = transmittance(values, majorant, row, *ray, math.inf, 1)
    t, _ = sample_free_flight(values, majorant, row, *ray, math.inf, 1)
    assert tr == 0.0 and math.isfinite(t)
    total, _, through, _, steps = _reservoir_walk(values, majorant, row, *ray, 1.0, 1)
    assert steps == MAX_TRACKING_STEPS + 1 and through == 0.0
    assert time.monotonic() - started < 60.0


def test_the_step_cap_never_fires_on_the_sample_scene():
    """Camera rays of the sample cumulus (delta tracking, ratio tracking, the forced
    scattering's reservoir walk) and shadow rays from their collisions to the sun."""
    scene = build_render_scene(load_scene_file(SAMPLE_SCENE))
    medium = scene.media[0]
    values, majorants, rows, suns, _ = scene.kernel_arguments()
    values, majorant, row = values[0], majorants[0], rows[0]
    sun = suns[0, :3]
    rng = np.random.default_rng(0)
    lo, hi = medium.world_bounds()
    most = 0
    for k in range(2000):
        target = rng.uniform(lo, hi)
        origin = target - 4.0 * np.linalg.norm(hi - lo) * (d := rng.normal(size=3)) / np.linalg.norm(d)
        direction = (target - origin) / np.linalg.norm(target - origin)
        ray = (*origin, *direction)
        for ratio in (False, True):
            steps, _ = tracking_steps(values, majorant, row, *ray, math.inf, k, ratio)
            most = max(most, steps)
        depth = majorant_depth(values, majorant, row, *ray)
        if depth > 0.0:
            *_, steps = _reservoir_walk(values, majorant, row, *ray, max(1.0, 16.0 / depth), k)
            most = max(most, steps)
        t, _ = sample_free_flight(values, majorant, row, *ray, math.inf, k)
        if math.isfinite(t):
            steps, _ = tracking_steps(values, majorant, row, *(origin + t * direction), *sun, math.inf, k, True)
            most = max(most, steps)
    assert 0 < most < MAX_TRACKING_STEPS // 100, most
