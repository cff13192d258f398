"""Volumes: VDB reading, trilinear lookups, majorant bounds, mip pyramid."""

import math

import numpy as np
import pytest
import torch

from rpnn.errors import RpnnError
from rpnn.tracing.medium import density_at
from rpnn.volume.grid import MAJORANT_CELL, Medium, build_mip_pyramid, majorant_grid, trilinear
from rpnn.volume.procedural import cumulus, random_cloud_shape
from rpnn.volume.vdb import read_float_grid, write_float_grid


def test_vdb_round_trip_keeps_active_box_and_transform(tmp_path):
    values = np.zeros((20, 10, 6), np.float32)
    values[3:9, 2:7, 1:4] = np.random.default_rng(0).uniform(0.1, 1, (6, 5, 3))
    path = tmp_path / "g.vdb"
    write_float_grid(path, "density", values, voxel_size=0.25, index_min=(-4, 2, 0))
    grid = read_float_grid(path, "density")
    np.testing.assert_array_equal(grid.index_min, [-4 + 3, 2 + 2, 1])
    np.testing.assert_array_equal(grid.values, values[3:9, 2:7, 1:4])
    np.testing.assert_allclose(grid.index_to_file, np.diag([0.25, 0.25, 0.25, 1.0]))


def _direct_trilinear(values, q):
    """Reference: sum over the 8 nearest voxel centres of the tent weights."""
    total = 0.0
    base = np.floor(q).astype(int)
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                idx = base + (dx, dy, dz)
                if np.all(idx >= 0) and np.all(idx < values.shape):
                    w = np.prod(1.0 - np.abs(q - idx))
                    total += w * values[tuple(idx)]
    return total


def test_trilinear_lookups_agree_and_are_zero_outside():
    rng = np.random.default_rng(1)
    values = rng.uniform(0, 1, (5, 6, 7)).astype(np.float32)
    q = rng.uniform(-2, 8, (300, 3))
    expected = np.array([_direct_trilinear(values, p) for p in q])
    numba_values = np.array([density_at(values, *p) for p in q])
    torch_values = trilinear(torch.from_numpy(values).double(), torch.from_numpy(q)).numpy()
    np.testing.assert_allclose(numba_values, expected, atol=1e-6)
    np.testing.assert_allclose(torch_values, expected, atol=1e-6)
    # Voxel centres sit at integer array coordinates; one voxel beyond the box is zero.
    assert density_at(values, 2.0, 3.0, 4.0) == pytest.approx(values[2, 3, 4])
    assert density_at(values, -1.0, 3.0, 4.0) == 0.0
    assert density_at(values, 5.0, 3.0, 4.0) == 0.0


def test_majorant_bounds_every_trilinear_value_in_its_cell():
    rng = np.random.default_rng(2)
    values = (rng.uniform(0, 1, (19, 13, 9)) ** 8).astype(np.float32)
    majorant = majorant_grid(values, MAJORANT_CELL)
    assert majorant.shape == tuple((n + MAJORANT_CELL) // MAJORANT_CELL for n in values.shape)
    q = rng.uniform(-1, 1, (20000, 3)) * 0.5 + rng.uniform(0, 1, (20000, 3)) * (np.array(values.shape) + 1) - 0.5
    q = np.clip(q, -1 + 1e-9, np.array(values.shape) - 1e-9)
    cells = np.floor((q + 1.0) / MAJORANT_CELL).astype(int)
    density = trilinear(torch.from_numpy(values).double(), torch.from_numpy(q)).numpy()
    bound = majorant[cells[:, 0], cells[:, 1], cells[:, 2]]
    assert np.all(density <= bound + 1e-6)
    # Tight: the bound is attained by a voxel value inside or next to the cell.
    assert majorant.max() == values.max()


def test_mip_pyramid_box_filters_and_pads_odd_sizes():
    values = torch.arange(5 * 4 * 3, dtype=torch.float32).reshape(5, 4, 3)
    levels = build_mip_pyramid(values, 3)
    assert [tuple(level.shape) for level in levels] == [(5, 4, 3), (3, 2, 2), (2, 1, 1)]
    assert float(levels[1][0, 0, 0]) == pytest.approx(float(values[:2, :2, :2].mean()))
    # The odd last slab is averaged with the zero padding outside the volume.
    assert float(levels[1][2, 0, 0]) == pytest.approx(float(values[4:, :2, :2].sum()) / 8)
    constant = build_mip_pyramid(torch.ones(8, 8, 8), 4)
    assert all(torch.allclose(level, torch.ones_like(level)) for level in constant)


@pytest.mark.parametrize("bad, message", [(np.nan, "NaN"), (np.inf, "NaN or infinite"), (-1.0, "negative")])
def test_bad_densities_are_refused(bad, message):
    values = np.ones((4, 4, 4), np.float32)
    values[1, 2, 3] = bad
    with pytest.raises(RpnnError, match=message):
        Medium("cloud", torch.from_numpy(values), np.zeros(3, int), np.eye(4), 1.0, np.ones(3), np.zeros(4))


def test_world_bounds_cover_trilinear_support():
    medium = Medium("m", torch.ones(4, 4, 4), np.array([10, 0, 0]), np.diag([0.5, 0.5, 0.5, 1.0]), 1.0,
                    np.ones(3), np.zeros(4))
    lo, hi = medium.world_bounds()
    np.testing.assert_allclose(lo, [4.5, -0.5, -0.5])
    np.testing.assert_allclose(hi, [7.0, 2.0, 2.0])
    assert math.isclose(medium.packed()[0], 2.0)


def test_procedural_cloud_is_reproducible_and_leaves_torch_threads_alone():
    previous = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        shape = random_cloud_shape(np.random.default_rng(3), 24)
        first = cumulus(shape, seed=11)
        assert torch.get_num_threads() == 2
        np.testing.assert_array_equal(first, cumulus(shape, seed=11))
        assert first.dtype == np.float32 and 0.0 <= first.min() and first.max() <= 1.0 and first.max() > 0.5
        assert not first[[0, -1]].any() and not first[:, [0, -1]].any() and not first[:, :, [0, -1]].any()
    finally:
        torch.set_num_threads(previous)
