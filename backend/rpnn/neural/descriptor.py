"""The hierarchical stencil descriptor of Kallweit et al. 2017, batched in torch.

K levels of 5 x 5 x 9 density lookups around a point in a frame aligned with the light,
spaced 0.5 mean free paths x 2^k (optical, not metric, distance), each from the mip
level closest to its spacing, plus the angle gamma between view and light. Conventions
and tests: docs/rpnn.md, "Descriptor".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from numba import njit, prange

from ..frame import orthonormal_basis
from ..tracing.medium import density_at
from ..volume.grid import Medium, trilinear

STENCIL_XY = tuple(range(-2, 3))
STENCIL_Z = tuple(range(-2, 7))
POINTS_PER_LEVEL = len(STENCIL_XY) ** 2 * len(STENCIL_Z)  # 225


@dataclass(frozen=True)
class DescriptorConfig:
    levels: int = 10
    base_spacing_mfp: float = 0.5


@dataclass
class Descriptor:
    densities: torch.Tensor  # (N, levels, 225) float32
    gamma: torch.Tensor  # (N,) float32, radians


def stencil_offsets(device: torch.device | str = "cpu") -> torch.Tensor:
    """(225, 3) integer offsets (i, j, m) in units of the level spacing, in the local frame."""
    grid = [(i, j, m) for i in STENCIL_XY for j in STENCIL_XY for m in STENCIL_Z]
    return torch.tensor(grid, dtype=torch.float64, device=device)


def local_frame(view: torch.Tensor, toward_light: torch.Tensor) -> torch.Tensor:
    """(N, 3, 3) rows x, y, z of the local frame for unit (N, 3) directions."""
    z = toward_light / toward_light.norm(dim=-1, keepdim=True)
    x = torch.cross(z, view, dim=-1)
    length = x.norm(dim=-1, keepdim=True)
    # Degenerate frame (view parallel to the light): Duff et al.'s basis of z.
    sign = torch.where(z[:, 2] >= 0, 1.0, -1.0).to(z.dtype)
    a = -1.0 / (sign + z[:, 2])
    any_x = torch.stack([1.0 + sign * z[:, 0] ** 2 * a, sign * z[:, 0] * z[:, 1] * a, -sign * z[:, 0]], dim=-1)
    x = torch.where(length > 1e-9, x / length.clamp_min(1e-30), any_x)
    y = torch.cross(x, z, dim=-1)
    return torch.stack([x, y, z], dim=1)


def voxel_size(medium: Medium) -> float:
    """Geometric-mean world size of one voxel."""
    return abs(float(np.linalg.det(medium.index_to_world[:3, :3]))) ** (1.0 / 3.0)


def mip_level_for_spacing(spacing: float, voxel: float, available: int) -> int:
    if spacing <= voxel:
        return 0
    return min(available - 1, int(round(math.log2(spacing / voxel))))


def stencil_points(points: torch.Tensor, view: torch.Tensor, toward_light: torch.Tensor, spacing: float) -> torch.Tensor:
    """(N, 225, 3) world positions of one level's stencil points."""
    frame = local_frame(view, toward_light)
    offsets = stencil_offsets(points.device) * spacing
    return points[:, None, :] + torch.einsum("pc,ncd->npd", offsets, frame)


@njit(cache=True, parallel=True)
def _descriptor_kernel(mips, level_mip, spacings, world_to_array, points, view, toward_light, scale, out):
    """CPU kernel: the same frame, stencil and lookups as the torch path in
    compute_descriptor, with the tracer's own trilinear lookup and no temporaries;
    adds scale x the lookups of one medium to out."""
    for n in prange(points.shape[0]):
        zx, zy, zz = toward_light[n, 0], toward_light[n, 1], toward_light[n, 2]
        inv = 1.0 / math.sqrt(zx * zx + zy * zy + zz * zz)
        zx, zy, zz = zx * inv, zy * inv, zz * inv
        vx, vy, vz = view[n, 0], view[n, 1], view[n, 2]
        xx, xy, xz = zy * vz - zz * vy, zz * vx - zx * vz, zx * vy - zy * vx
        length = math.sqrt(xx * xx + xy * xy + xz * xz)
        if length > 1e-9:
            xx, xy, xz = xx / length, xy / length, xz / length
        else:
            xx, xy, xz, _, _, _ = orthonormal_basis(zx, zy, zz)
        yx, yy, yz = xy * zz - xz * zy, xz * zx - xx * zz, xx * zy - xy * zx
        # Frame axes and the point in array coordinates of the fine grid.
        ax = (world_to_array[0, 0] * xx + world_to_array[0, 1] * xy + world_to_array[0, 2] * xz,
              world_to_array[1, 0] * xx + world_to_array[1, 1] * xy + world_to_array[1, 2] * xz,
              world_to_array[2, 0] * xx + world_to_array[2, 1] * xy + world_to_array[2, 2] * xz)
        ay = (world_to_array[0, 0] * yx + world_to_array[0, 1] * yy + world_to_array[0, 2] * yz,
              world_to_array[1, 0] * yx + world_to_array[1, 1] * yy + world_to_array[1, 2] * yz,
              world_to_array[2, 0] * yx + world_to_array[2, 1] * yy + world_to_array[2, 2] * yz)
        az = (world_to_array[0, 0] * zx + world_to_array[0, 1] * zy + world_to_array[0, 2] * zz,
              world_to_array[1, 0] * zx + world_to_array[1, 1] * zy + world_to_array[1, 2] * zz,
              world_to_array[2, 0] * zx + world_to_array[2, 1] * zy + world_to_array[2, 2] * zz)
        px, py, pz = points[n, 0], points[n, 1], points[n, 2]
        cx = world_to_array[0, 0] * px + world_to_array[0, 1] * py + world_to_array[0, 2] * pz + world_to_array[0, 3]
        cy = world_to_array[1, 0] * px + world_to_array[1, 1] * py + world_to_array[1, 2] * pz + world_to_array[1, 3]
        cz = world_to_array[2, 0] * px + world_to_array[2, 1] * py + world_to_array[2, 2] * pz + world_to_array[2, 3]
        for k in range(level_mip.shape[0]):
            values = mips[level_mip[k]]
            inv_scale = 0.5 ** level_mip[k]  # a power of two: multiplying by it is exact
            s = spacings[k]
            # Step along each 9-point column toward the light instead of recomputing
            # every point (the kernel's cost is in these lookups: 1.5x faster).
            dx, dy, dz = s * inv_scale * az[0], s * inv_scale * az[1], s * inv_scale * az[2]
            p = 0
            for i in range(-2, 3):
                for j in range(-2, 3):
                    qx = (cx + s * (i * ax[0] + j * ay[0] - 2 * az[0]) + 0.5) * inv_scale - 0.5
                    qy = (cy + s * (i * ax[1] + j * ay[1] - 2 * az[1]) + 0.5) * inv_scale - 0.5
                    qz = (cz + s * (i * ax[2] + j * ay[2] - 2 * az[2]) + 0.5) * inv_scale - 0.5
                    for m in range(9):  # STENCIL_Z, from -2
                        out[n, k, p] += scale * density_at(values, qx + m * dx, qy + m * dy, qz + m * dz)
                        p += 1


def compute_descriptor(media: Medium | Sequence[Medium], points: torch.Tensor, view: torch.Tensor,
                       toward_light: torch.Tensor, config: DescriptorConfig = DescriptorConfig(), chunk: int = 4096,
                       use_torch: bool | None = None) -> Descriptor:
    """Descriptors for N world points (N, 3), unit ray directions and light directions
    (N, 3), on the media's device: the numba kernel on the CPU, torch grid_sample in
    chunks of `chunk` points elsewhere (`use_torch` forces the torch path; both are
    tested to agree).

    Several media (volume objects): the stencil reads their summed extinction, in units
    of the largest medium extinction (spacings in its mean free paths), each medium from
    its own mip pyramid. One medium reads its grid values, as in training."""
    media = [media] if isinstance(media, Medium) else list(media)
    device = media[0].values.device
    points = torch.as_tensor(points, dtype=torch.float64, device=device)
    view = torch.as_tensor(view, dtype=torch.float64, device=device)
    toward_light = torch.as_tensor(toward_light, dtype=torch.float64, device=device).expand_as(points).contiguous()
    reference = max(m.extinction for m in media)
    mfp = 1.0 / reference if reference > 0 else math.inf
    base = config.base_spacing_mfp * mfp
    spacings = [base * 2 ** k for k in range(config.levels)]
    out = torch.zeros((points.shape[0], config.levels, POINTS_PER_LEVEL), dtype=torch.float32, device=device)
    gamma = torch.arccos((view * toward_light).sum(dim=-1).clamp(-1.0, 1.0)).to(torch.float32)
    on_cpu = not (device.type != "cpu" if use_torch is None else use_torch)
    for medium in media:
        scale = medium.extinction / reference if reference > 0 else 1.0
        _add_lookups(medium, scale, spacings, points, view, toward_light, out, chunk, on_cpu)
    return Descriptor(out, gamma)


def _add_lookups(medium: Medium, scale: float, spacings: list[float], points: torch.Tensor, view: torch.Tensor,
                 toward_light: torch.Tensor, out: torch.Tensor, chunk: int, on_cpu: bool) -> None:
    """Add scale x one medium's stencil densities to out (N, levels, 225)."""
    device = medium.values.device
    voxel = voxel_size(medium)
    available = max(1, int(math.ceil(math.log2(max(medium.values.shape)))) + 1)
    levels = [mip_level_for_spacing(s, voxel, available) for s in spacings]
    pyramid = medium.mip_pyramid(max(levels) + 1)
    world_to_array = torch.as_tensor(np.linalg.inv(medium.array_to_world), dtype=torch.float64, device=device)
    if on_cpu:
        _descriptor_kernel(tuple(level.numpy() for level in pyramid), np.array(levels, dtype=np.int64),
                           np.array(spacings), world_to_array.numpy(), points.numpy(), view.numpy(),
                           toward_light.numpy(), float(scale), out.numpy())
        return
    offsets = stencil_offsets(device)
    for start in range(0, points.shape[0], chunk):
        sl = slice(start, start + chunk)
        # Stencil offsets in array units of the fine grid, then per level a scaled copy
        # around the point (float32: lookups need no more).
        frame = local_frame(view[sl], toward_light[sl])
        offsets_array = torch.einsum("pc,ncd,ed->npe", offsets, frame, world_to_array[:3, :3]).to(torch.float32)
        center = (points[sl] @ world_to_array[:3, :3].T + world_to_array[:3, 3]).to(torch.float32)
        for k, mip in enumerate(levels):
            q = center[:, None, :] + spacings[k] * offsets_array
            q = (q + 0.5) / 2 ** mip - 0.5
            out[sl, k] += scale * trilinear(pyramid[mip], q)
