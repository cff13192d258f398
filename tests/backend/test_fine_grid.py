"""Cycles' copy of a scene with its optically thick voxels refined (rpnn.cycles.fine_grid)."""

import math

import numpy as np
import pytest
import torch

from rpnn.cycles.fine_grid import MAX_REFINED_VOXELS, refined_for_cycles, refined_grid, refinements_needed
from rpnn.errors import RpnnError
from rpnn.scene.format import load_scene_file
from rpnn.volume.grid import trilinear
from rpnn.volume.vdb import VdbGrid, read_float_grid, write_float_grid
from scenes import box_matrix, scene_dict, write_grid, write_scene

# A voxel grid turned, sheared, scaled and moved: the refinement must keep every one.
AFFINE = np.array([[0.1, 0.02, 0.0, 1.5], [-0.03, 0.12, 0.01, -2.0], [0.0, 0.0, 0.09, 0.25], [0, 0, 0, 1.0]])


def _field(grid: VdbGrid, world: np.ndarray) -> np.ndarray:
    """The grid's trilinear density at world points."""
    index = (np.linalg.inv(grid.index_to_file) @ np.c_[world, np.ones(len(world))].T).T[:, :3]
    q = torch.from_numpy(index - grid.index_min)
    return trilinear(torch.from_numpy(grid.values.astype(np.float64)), q).numpy()


def test_an_affine_grid_transform_is_written_and_read_back(tmp_path):
    values = np.random.default_rng(0).random((4, 5, 6), dtype=np.float32) + 0.1
    write_float_grid(tmp_path / "g.vdb", "density", values, index_min=(-2, 3, 1), index_to_file=AFFINE)
    grid = read_float_grid(tmp_path / "g.vdb", "density")
    np.testing.assert_allclose(grid.index_to_file, AFFINE, atol=1e-12)
    assert tuple(grid.index_min) == (-2, 3, 1)
    np.testing.assert_array_equal(grid.values, values)


def test_a_refined_grid_holds_the_same_trilinear_field_where_it_was(tmp_path):
    values = np.random.default_rng(1).random((5, 4, 6), dtype=np.float32) + 0.1
    grid = VdbGrid("density", values, np.array([-2, 3, 1]), AFFINE)
    fine = refined_grid(grid, 2)
    assert fine.values.shape == (25, 21, 29)  # 4 (n + 1) + 1 per axis: a ring of zero voxels first
    # Random world points inside and around the grid's box: the density is the same.
    corners = (grid.index_min + np.array([-1.5, -1.5, -1.5]), grid.index_min + np.array(values.shape) + 0.5)
    index = np.random.default_rng(2).uniform(*corners, size=(2000, 3))
    world = (AFFINE @ np.c_[index, np.ones(len(index))].T).T[:, :3]
    np.testing.assert_allclose(_field(fine, world), _field(grid, world), atol=1e-5)


def test_refinements_halve_the_voxel_until_the_target_or_the_voxel_cap():
    assert refinements_needed((9, 9, 9), 2.0, 3.0) == (0, False)
    assert refinements_needed((9, 9, 9), 12.5, 3.0) == (3, False)  # 12.5 / 8 = 1.6
    assert refinements_needed((9, 9, 9), 12.0, 3.0) == (2, False)  # 12 / 4 = 3: enough
    side = round(MAX_REFINED_VOXELS ** (1 / 3))  # a grid that fits once refined, not twice
    assert refinements_needed((side // 2 - 2,) * 3, 40.0, 3.0) == (1, True)
    assert refinements_needed((side,) * 3, 40.0, 3.0) == (0, True)


def _scene(tmp_path, density: float):
    values = np.zeros((8, 8, 8), np.float32)
    values[2:6, 2:6, 2:6] = 1.0
    vdb = write_grid(tmp_path, values)
    return load_scene_file(write_scene(tmp_path, scene_dict(str(vdb), box_matrix(2.0, 8), density=density)))


def test_cycles_gets_a_dense_scene_refined_and_a_thin_one_as_it_is(tmp_path):
    thin = _scene(tmp_path, density=4.0)  # 4 x 0.25 = 1 mean free path per voxel
    grids = refined_for_cycles(thin, tmp_path / "thin")
    assert grids.scene is thin and grids.refinements == [0] and grids.thickness == [pytest.approx(1.0)]

    dense = _scene(tmp_path, density=50.0)  # 12.5 per voxel: 8x finer for 3
    grids = refined_for_cycles(dense, tmp_path / "dense")
    assert grids.refinements == [3] and grids.thickness == [pytest.approx(12.5 / 8)] and not grids.warnings
    spec, original = grids.scene.volumes[0], dense.volumes[0]
    np.testing.assert_allclose(spec.index_to_world, original.index_to_world @ np.diag([1 / 8] * 3 + [1.0]))
    np.testing.assert_array_equal(spec.object_to_world, original.object_to_world)
    assert spec.density == original.density and spec.vdb != original.vdb
    fine = read_float_grid(spec.vdb, spec.grid)
    # The active 4^3 block and the ramp to zero around it: 8 (4 + 1) - 1 voxels per axis.
    assert fine.values.shape == (39, 39, 39) and fine.values.max() == 1.0
    # The refined file holds the old grid's field in world space (index_to_world of each scene).
    old = read_float_grid(original.vdb, original.grid)
    world = np.random.default_rng(3).uniform(-1.2, 1.2, size=(500, 3))
    as_world = lambda g, m: VdbGrid(g.name, g.values, g.index_min, m)  # noqa: E731
    np.testing.assert_allclose(_field(as_world(fine, spec.index_to_world), world),
                               _field(as_world(old, original.index_to_world), world), atol=1e-5)

    with pytest.raises(RpnnError, match="voxel thickness is 0"):
        refined_for_cycles(dense, tmp_path / "bad", 0.0)
    assert refined_for_cycles(dense, tmp_path / "off", math.inf).scene is dense
