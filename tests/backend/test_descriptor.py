"""The stencil descriptor: frame, level scaling, mip filtering, outside, degenerate frame."""

import math

import numpy as np
import pytest
import torch

from rpnn.neural.descriptor import (POINTS_PER_LEVEL, DescriptorConfig, compute_descriptor, local_frame,
                             mip_level_for_spacing, stencil_points)
from rpnn.volume.grid import Medium


def _medium(values, voxel=0.1, extinction=10.0):
    values = torch.as_tensor(values, dtype=torch.float32)
    n = np.array(values.shape)
    index_to_world = np.diag([voxel, voxel, voxel, 1.0])
    index_to_world[:3, 3] = -0.5 * voxel * (n - 1)  # centred on the origin
    return Medium("m", values, np.zeros(3, int), index_to_world, extinction, np.ones(3), np.zeros(4))


def _t(*rows):
    return torch.tensor(rows, dtype=torch.float64)


def test_frame_orientation_follows_the_convention():
    frame = local_frame(_t([1.0, 0.0, 0.0]), _t([0.0, 0.0, 1.0]))[0]
    # z toward the light, x = z cross view, y = x cross z.
    np.testing.assert_allclose(frame[2], [0, 0, 1])
    np.testing.assert_allclose(frame[0], [0, 1, 0])
    np.testing.assert_allclose(frame[1], [1, 0, 0])


def test_frame_is_orthonormal_and_degenerate_view_is_handled():
    rng = np.random.default_rng(0)
    light = torch.from_numpy(rng.normal(size=(50, 3)))
    light /= light.norm(dim=1, keepdim=True)
    views = torch.cat([light[:25], -light[25:]])  # exactly parallel and antiparallel
    frames = local_frame(views, light)
    assert torch.isfinite(frames).all()
    gram = frames @ frames.transpose(1, 2)
    np.testing.assert_allclose(gram.numpy(), np.broadcast_to(np.eye(3), gram.shape), atol=1e-9)
    np.testing.assert_allclose(frames[:, 2].numpy(), light.numpy(), atol=1e-12)
    medium = _medium(np.ones((16, 16, 16)))
    d = compute_descriptor(medium, torch.zeros(50, 3), views, light, DescriptorConfig(levels=2))
    assert torch.isfinite(d.densities).all()
    np.testing.assert_allclose(d.gamma[:25].numpy(), 0.0, atol=1e-3)
    np.testing.assert_allclose(d.gamma[25:].numpy(), math.pi, atol=1e-3)


def test_levels_double_in_size_and_reach_toward_the_light():
    x = _t([0.3, -0.2, 0.1])
    view = _t([0.0, 1.0, 0.0])
    light = _t([0.0, 0.0, 1.0])
    level0 = stencil_points(x, view, light, 0.5) - x
    level3 = stencil_points(x, view, light, 0.5 * 2 ** 3) - x
    np.testing.assert_allclose(level3.numpy(), 8 * level0.numpy(), atol=1e-12)
    assert level0.shape == (1, POINTS_PER_LEVEL, 3)
    along_light = level0[0] @ light[0]
    assert along_light.min() == pytest.approx(-1.0) and along_light.max() == pytest.approx(3.0)


def test_constant_density_gives_a_constant_descriptor_at_every_level():
    medium = _medium(np.full((128, 128, 128), 0.7), voxel=0.05, extinction=40.0)  # 6.4 units wide
    rng = np.random.default_rng(1)
    views = torch.from_numpy(rng.normal(size=(20, 3)))
    views /= views.norm(dim=1, keepdim=True)
    # 5 levels span at most 3 * 0.5 * 16 mfp = 0.6 units from the origin: inside.
    d = compute_descriptor(medium, torch.zeros(20, 3), views, _t([0.0, 0.0, 1.0]), DescriptorConfig(levels=5))
    np.testing.assert_allclose(d.densities.numpy(), 0.7, rtol=1e-5)


def test_spacing_is_relative_to_the_mean_free_path():
    rng = np.random.default_rng(2)
    values = rng.uniform(0, 1, (32, 32, 32))
    view, light = _t([1.0, 0.0, 0.0]), _t([0.0, 0.0, 1.0])
    thin = compute_descriptor(_medium(values, voxel=0.1, extinction=5.0), _t([0.1, 0.1, 0.0]), view, light,
                              DescriptorConfig(levels=2))
    # Twice the size and half the extinction: the same cloud in optical terms.
    big = compute_descriptor(_medium(values, voxel=0.2, extinction=2.5), _t([0.2, 0.2, 0.0]), view, light,
                             DescriptorConfig(levels=2))
    np.testing.assert_allclose(thin.densities.numpy(), big.densities.numpy(), atol=1e-5)


def test_coarse_levels_read_filtered_density():
    # A voxel checkerboard: point samples at voxel centres alias to 0 or 1, filtered levels see 1/2.
    i, j, k = np.meshgrid(*[np.arange(96)] * 3, indexing="ij")
    medium = _medium(((i + j + k) % 2).astype(np.float32), voxel=0.1, extinction=5.0)  # s_0 = 0.1 = 1 voxel
    assert mip_level_for_spacing(0.1 * 2 ** 3, 0.1, 7) == 3
    # At a voxel centre, placed so the coarsest stencil (z from -1.6 to +4.8) stays inside.
    d = compute_descriptor(medium, _t([0.05, 0.05, -0.95]), _t([1.0, 0.0, 0.0]), _t([0.0, 0.0, 1.0]),
                           DescriptorConfig(levels=4))
    level0 = d.densities[0, 0]
    coarse = d.densities[0, 3]
    assert level0.min() < 0.05 and level0.max() > 0.95  # the finest level sees the pattern
    np.testing.assert_allclose(coarse.numpy(), 0.5, atol=0.02)


def test_points_outside_the_volume_read_zero():
    medium = _medium(np.ones((8, 8, 8)))
    d = compute_descriptor(medium, _t([50.0, 0.0, 0.0]), _t([1.0, 0.0, 0.0]), _t([0.0, 0.0, 1.0]),
                           DescriptorConfig(levels=3))
    assert torch.all(d.densities == 0.0)


def _reverse_i(densities):
    # The stencil is ordered i (the frame's x), then j, then m.
    return densities.reshape(*densities.shape[:-1], 5, 5, 9).flip(-3).reshape(densities.shape)


def test_mirrored_cloud_gives_the_mirrored_descriptor():
    # Light along +z, views in the y-z plane: the frame's x axis is world -x or +x, so the
    # cloud mirrored across the plane x = 0 must give the descriptor with i reversed at
    # points on that plane, at every level (the 16-voxel grid and its mips are symmetric
    # about x = 0). Catches a wrong frame axis, stencil order or lookup offset.
    rng = np.random.default_rng(3)
    values = rng.uniform(0, 1, (16, 16, 16))
    original = _medium(values, voxel=0.1, extinction=10.0)
    mirror = _medium(values[::-1].copy(), voxel=0.1, extinction=10.0)
    points = torch.from_numpy(np.column_stack([np.zeros(6), rng.uniform(-0.4, 0.4, (6, 2))]))
    angles = rng.uniform(0, 2 * math.pi, 6)
    views = torch.from_numpy(np.column_stack([np.zeros(6), np.cos(angles), np.sin(angles)]))
    light = _t([0.0, 0.0, 1.0]).expand(6, 3)
    config = DescriptorConfig(levels=3)
    d = compute_descriptor(original, points, views, light, config)
    m = compute_descriptor(mirror, points, views, light, config)
    assert (d.densities - m.densities).abs().max() > 0.1  # the mirror image is a different cloud
    np.testing.assert_allclose(_reverse_i(d.densities).numpy(), m.densities.numpy(), atol=1e-5)


def test_cpu_kernel_and_torch_path_agree():
    rng = np.random.default_rng(7)
    medium = _medium(rng.uniform(0, 1, (20, 24, 16)), voxel=0.1, extinction=4.0)
    points = torch.from_numpy(rng.uniform(-1, 1, (40, 3)))
    views = torch.nn.functional.normalize(torch.from_numpy(rng.normal(size=(40, 3))), dim=1)
    lights = torch.nn.functional.normalize(torch.from_numpy(rng.normal(size=(40, 3))), dim=1)
    views[:5] = lights[:5]  # the degenerate frame too
    config = DescriptorConfig(levels=4)
    kernel = compute_descriptor(medium, points, views, lights, config, use_torch=False)
    batched = compute_descriptor(medium, points, views, lights, config, use_torch=True)
    assert kernel.densities.abs().sum() > 100
    np.testing.assert_allclose(kernel.densities.numpy(), batched.densities.numpy(), atol=2e-5)
