"""A heterogeneous medium: dense densities over the active box, a majorant grid for
tracking, a mip pyramid for the stencil descriptor.

Coordinates: "array coordinates" q = index - index_min, so voxel (i, j, k) of
`values` has its centre at q = (i, j, k) (OpenVDB convention: voxel centres at
integer index coordinates). Density is trilinear between voxel centres and zero
outside the active box, so the medium occupies the open box -1 < q < n.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
from numba import njit, prange

from ..errors import RpnnError
from ..phase import PHASE_PARAMS

MAJORANT_CELL = 8  # voxels per majorant cell edge
# The largest optical thickness of one voxel (along its longest edge) a volume may have.
# A dense cloud has about 1-100 per voxel; far beyond that a volume is an opaque solid,
# and its rays would need more tracking steps than the tracker's cap (MAX_TRACKING_STEPS
# in rpnn.tracing.medium) allows.
MAX_VOXEL_OPTICAL_THICKNESS = 1e4

# Layout of a packed medium row (float64), read by rpnn.tracing.medium.
WORLD_TO_ARRAY = slice(0, 12)  # 3x4 affine, world point -> array coordinates q
EXTINCTION = 12  # extinction per world unit at grid value 1
ALBEDO_START = 13  # RGB
PHASE_START = 16  # PHASE_PARAMS values
CELL = PHASE_START + PHASE_PARAMS
MEDIUM_ROW = CELL + 1


@dataclass
class Medium:
    """One volume object as the tracer sees it."""

    name: str
    values: torch.Tensor  # float32 (nx, ny, nz) grid values, CPU or CUDA
    index_min: np.ndarray  # int index coordinate of values[0, 0, 0]
    index_to_world: np.ndarray  # 4x4 float64
    extinction: float  # per world unit at grid value 1
    albedo: np.ndarray  # RGB single-scattering albedo
    phase: np.ndarray  # phase parameter row, see rpnn.phase
    majorant: torch.Tensor = field(init=False)  # float32 coarse per-cell maximum of `values`
    _mips: list[torch.Tensor] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        check_densities(self.values, self.name)
        check_optical_thickness(self.values, self.extinction, self.index_to_world, self.name)
        self.majorant = torch.from_numpy(majorant_grid(self.values.cpu().numpy(), MAJORANT_CELL)).to(
            self.values.device)

    @property
    def array_to_world(self) -> np.ndarray:
        shift = np.eye(4)
        shift[:3, 3] = self.index_min
        return self.index_to_world @ shift

    def world_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned world box around the region where density can be nonzero."""
        n = np.array(self.values.shape, dtype=np.float64)
        corners = np.array([[x, y, z, 1.0] for x in (-1.0, n[0]) for y in (-1.0, n[1]) for z in (-1.0, n[2])])
        world = corners @ self.array_to_world.T
        return world[:, :3].min(axis=0), world[:, :3].max(axis=0)

    def packed(self) -> np.ndarray:
        row = np.zeros(MEDIUM_ROW)
        row[WORLD_TO_ARRAY] = np.linalg.inv(self.array_to_world)[:3, :4].ravel()
        row[EXTINCTION] = self.extinction
        row[ALBEDO_START:ALBEDO_START + 3] = self.albedo
        row[PHASE_START:PHASE_START + PHASE_PARAMS] = self.phase
        row[CELL] = MAJORANT_CELL
        return row

    def mip_pyramid(self, levels: int) -> list[torch.Tensor]:
        """Level 0 is `values`; level k averages 2^k voxels per axis (box filter), so
        a level's voxel is 2^k index units wide with its centre at the mean of the
        fine centres it covers. Computed once, on the grid's device."""
        if self._mips is None or len(self._mips) < levels:
            self._mips = build_mip_pyramid(self.values, levels)
        return self._mips[:levels]


def check_densities(values: torch.Tensor, name: str) -> None:
    if values.numel() == 0 or min(values.shape) == 0:
        raise RpnnError(f"volume '{name}': the density grid has zero resolution",
                        "export a volume with at least one active voxel")
    if not bool(torch.isfinite(values).all()):
        raise RpnnError(f"volume '{name}': the density grid contains NaN or infinite values",
                        "fix the simulation or clamp the grid before export")
    if float(values.min()) < 0.0:
        raise RpnnError(f"volume '{name}': the density grid has negative values (min {float(values.min()):g})",
                        "clamp densities to be >= 0 before export")


def check_optical_thickness(values: torch.Tensor, extinction: float, index_to_world: np.ndarray, name: str) -> None:
    """Refuse a volume whose densest voxel is optically thicker than MAX_VOXEL_OPTICAL_THICKNESS."""
    if not math.isfinite(extinction) or extinction < 0.0:
        raise RpnnError(f"volume '{name}': the density scale is {extinction:g}", "use a finite density >= 0")
    peak = float(values.max())
    voxel = voxel_size(index_to_world)
    thickness = peak * extinction * voxel
    if thickness > MAX_VOXEL_OPTICAL_THICKNESS:
        raise RpnnError(f"volume '{name}': its densest voxel has an optical thickness of {thickness:.3g} (grid value "
                        f"{peak:.3g} x density {extinction:.3g} x voxel size {voxel:.3g}), far beyond any cloud "
                        f"(about 1-100 per voxel); the renderer accepts up to {MAX_VOXEL_OPTICAL_THICKNESS:g}",
                        f"lower the volume's density, or scale its grid values by "
                        f"{0.1 * MAX_VOXEL_OPTICAL_THICKNESS / thickness:.2g} or less")


def voxel_size(index_to_world: np.ndarray) -> float:
    """A voxel's longest edge in world units."""
    return float(np.linalg.norm(np.asarray(index_to_world, dtype=np.float64)[:3, :3], axis=0).max())


@njit(cache=True, parallel=True)
def majorant_grid(values: np.ndarray, cell: int) -> np.ndarray:
    """Per-cell maximum density over all voxels that can influence a trilinear lookup
    inside the cell. Cell c spans array coordinates [c*cell - 1, (c+1)*cell - 1), so
    the grid covers the whole medium box [-1, n]."""
    nx, ny, nz = values.shape
    mx = (nx + cell) // cell
    my = (ny + cell) // cell
    mz = (nz + cell) // cell
    out = np.zeros((mx, my, mz), dtype=np.float32)
    for cx in prange(mx):
        x0 = max(cx * cell - 1, 0)
        x1 = min((cx + 1) * cell, nx - 1)
        for cy in range(my):
            y0 = max(cy * cell - 1, 0)
            y1 = min((cy + 1) * cell, ny - 1)
            for cz in range(mz):
                z0 = max(cz * cell - 1, 0)
                z1 = min((cz + 1) * cell, nz - 1)
                m = np.float32(0.0)
                for i in range(x0, x1 + 1):
                    for j in range(y0, y1 + 1):
                        for k in range(z0, z1 + 1):
                            if values[i, j, k] > m:
                                m = values[i, j, k]
                out[cx, cy, cz] = m
    return out


def build_mip_pyramid(values: torch.Tensor, levels: int) -> list[torch.Tensor]:
    pyramid = [values]
    for _ in range(1, levels):
        finer = pyramid[-1]
        # Odd sizes get one zero voxel (the medium is zero outside the box) so every
        # coarse voxel covers exactly 2x2x2 fine ones.
        pad = [0, finer.shape[2] % 2, 0, finer.shape[1] % 2, 0, finer.shape[0] % 2]
        batched = finer[None, None]
        if any(pad):  # padding copies the level: only when a size is odd
            batched = torch.nn.functional.pad(batched, pad)
        pyramid.append(torch.nn.functional.avg_pool3d(batched, 2)[0, 0])
    return pyramid


def trilinear(values: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Batched trilinear lookup at array coordinates q (..., 3), zero outside the grid.

    The torch twin of the tracer's scalar lookup (tested to agree), for the
    descriptor, which gathers many points at once on CPU or CUDA: grid_sample with
    align_corners (voxel centres at integer q) and zero padding.
    """
    sizes = values.shape
    if min(sizes) < 2:  # grid_sample cannot fall off to zero across a one-voxel axis
        pad = [p for n in reversed(sizes) for p in ((1, 1) if n < 2 else (0, 0))]
        values = torch.nn.functional.pad(values, pad)
        q = q + torch.tensor([1.0 if n < 2 else 0.0 for n in sizes], dtype=q.dtype, device=q.device)
        sizes = values.shape
    scale = torch.tensor([2.0 / (n - 1) for n in sizes], dtype=q.dtype, device=q.device)
    grid = (q * scale - 1.0).flip(-1)  # grid_sample wants (x -> last axis, ..., z -> first axis)
    flat = grid.reshape(1, -1, 1, 1, 3).to(values.dtype)
    out = torch.nn.functional.grid_sample(values[None, None], flat, mode="bilinear", padding_mode="zeros",
                                          align_corners=True)
    return out.reshape(q.shape[:-1])


def refine_trilinear(values: np.ndarray) -> np.ndarray:
    """The same trilinear field on a grid of half the voxel size: new voxel j sits at old
    array coordinate j / 2 and holds the field's value there (multilinear interpolation
    reproduces a multilinear field exactly), shape 2 n - 1 per axis."""
    for axis in range(3):
        n = values.shape[axis]
        out = np.zeros(values.shape[:axis] + (2 * n - 1,) + values.shape[axis + 1:], np.float32)
        index = [slice(None)] * 3
        index[axis] = slice(0, None, 2)
        out[tuple(index)] = values
        index[axis] = slice(1, None, 2)
        out[tuple(index)] = 0.5 * (np.take(values, range(n - 1), axis) + np.take(values, range(1, n), axis))
        values = out
    return values
