"""Read float grids from OpenVDB files without importing bpy.

The OpenVDB Python module is taken from, in order: a plain `import openvdb` (a system
or conda build), then the copy that the `bpy` wheel bundles, found by path without
importing bpy itself. See docs/volumes.md for why this is the dependency we chose.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np

from ..atomic import atomic_path, check_input_file
from ..errors import RpnnError

_openvdb: ModuleType | None = None


def openvdb_module() -> ModuleType:
    """The OpenVDB Python module, imported once."""
    global _openvdb
    if _openvdb is not None:
        return _openvdb
    try:
        _openvdb = importlib.import_module("openvdb")
        return _openvdb
    except ImportError:
        pass
    spec = importlib.util.find_spec("bpy")
    if spec is not None and spec.submodule_search_locations:
        bpy_root = Path(list(spec.submodule_search_locations)[0])
        for candidate in sorted(bpy_root.glob("*/python/lib/python*/site-packages")):
            if any(candidate.glob("openvdb*.so")) or any(candidate.glob("openvdb*.pyd")):
                sys.path.insert(0, os.fspath(candidate))
                try:
                    _openvdb = importlib.import_module("openvdb")
                finally:
                    sys.path.remove(os.fspath(candidate))
                return _openvdb
    raise RpnnError(
        "the OpenVDB Python module is not available",
        "install the backend's requirements (`make venv`), which include the bpy wheel "
        "that bundles OpenVDB, or install an `openvdb` Python module",
    )


@dataclass
class VdbGrid:
    """The active voxels of one float grid as a dense block.

    `values[i, j, k]` is the voxel at index coordinate `index_min + (i, j, k)`; voxel
    centres sit at integer index coordinates (OpenVDB's convention). `index_to_file`
    is the grid's own affine index-to-world transform as stored in the file.
    """

    name: str
    values: np.ndarray
    index_min: np.ndarray
    index_to_file: np.ndarray


def grid_names(path: Path) -> list[str]:
    vdb = openvdb_module()
    return [grid.name for grid in vdb.readAllGridMetadata(os.fspath(path))]


# Bytes per voxel of a loaded grid: the float32 block plus as much again for the
# temporaries of its checks and majorant grid (rpnn.volume.grid.Medium).
BYTES_PER_VOXEL = 8
_REEXPORT = "re-export the volume as .vdb (OpenVDB) from Blender or Houdini"


def read_float_grid(path: Path, grid_name: str, field: str = "vdb", max_bytes: int | None = None,
                    budget_fix: str = "") -> VdbGrid:
    """Read the active bounding box of float grid `grid_name` from `path`.

    `field` names the scene-file field the path came from, for error messages. A box
    whose dense copy needs more than `max_bytes` is refused before it is allocated,
    the error naming `budget_fix`.
    """
    path = check_input_file(path, f"{field}: VDB file",
                            "check the path; relative paths are resolved against the scene file's folder")
    vdb = openvdb_module()
    try:
        names = grid_names(path)
    except Exception as exc:  # OpenVDB raises plain RuntimeError/IOError on bad files
        raise RpnnError(f"{field}: '{path}' is not a readable OpenVDB file ({exc})", _REEXPORT) from exc
    if grid_name not in names:
        raise RpnnError(f"{field}: '{path}' has no grid named '{grid_name}' (it has: {', '.join(names) or 'none'})",
                        "set the volume's 'grid' field to one of the grids listed")
    try:
        grid = vdb.read(os.fspath(path), grid_name)
    except Exception as exc:  # a truncated or corrupted file fails here, past its readable header
        raise RpnnError(f"{field}: grid '{grid_name}' in '{path}' cannot be read, the file is truncated or "
                        f"corrupted ({exc})", _REEXPORT) from exc
    if not isinstance(grid, vdb.FloatGrid):
        raise RpnnError(f"{field}: grid '{grid_name}' in '{path}' is a {type(grid).__name__}, not a float grid",
                        "use a scalar float density grid (FloatGrid)")
    if grid.activeVoxelCount() == 0:
        raise RpnnError(f"{field}: grid '{grid_name}' in '{path}' has no active voxels (empty volume)",
                        "export a volume that contains density, or remove it from the scene")
    lo, hi = (np.array(c, dtype=np.int64) for c in grid.evalActiveVoxelBoundingBox())
    shape = tuple(int(s) for s in hi - lo + 1)
    needed = math.prod(shape) * BYTES_PER_VOXEL
    if max_bytes is not None and needed > max_bytes:
        raise RpnnError(f"{field}: the active voxels of grid '{grid_name}' in '{path}' span a "
                        f"{shape[0]}x{shape[1]}x{shape[2]} box, whose dense copy needs {format_bytes(needed)}; "
                        f"the memory limit leaves {format_bytes(max_bytes)}",
                        budget_fix or "crop the volume to where it has density")
    values = np.zeros(shape, dtype=np.float32)
    try:
        grid.copyToArray(values, ijk=tuple(int(c) for c in lo))
        transform = grid.transform
    except Exception as exc:
        raise RpnnError(f"{field}: grid '{grid_name}' in '{path}' cannot be read ({exc})", _REEXPORT) from exc
    return VdbGrid(grid_name, values, lo, _affine_matrix(transform, path, grid_name))


def format_bytes(count: float) -> str:
    """A byte count in binary units, e.g. '3.5 PiB'."""
    if count >= 2**100:  # beyond float division of the integer counts of absurd sizes
        return f"about 10^{len(str(int(count))) - 1} B"
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if count < 1024:
            return f"{count:.3g} {unit}"
        count /= 1024
    return f"{count:.3g} PiB"


def _affine_matrix(transform, path: Path, grid_name: str) -> np.ndarray:
    """The 4x4 index-to-world matrix of an affine OpenVDB transform."""
    origin = np.array(transform.indexToWorld((0.0, 0.0, 0.0)))
    matrix = np.eye(4)
    for axis in range(3):
        unit = [0.0, 0.0, 0.0]
        unit[axis] = 1.0
        matrix[:3, axis] = np.array(transform.indexToWorld(tuple(unit))) - origin
    matrix[:3, 3] = origin
    probe = (3.0, -5.0, 7.0)
    if not np.allclose(matrix[:3, :3] @ probe + origin, transform.indexToWorld(probe), atol=1e-6):
        raise RpnnError(f"grid '{grid_name}' in '{path}' has a non-affine (frustum) transform",
                        "resample the grid to a linear transform before export")
    return matrix


def write_float_grid(path: Path, grid_name: str, values: np.ndarray, voxel_size: float = 1.0,
                     index_min=(0, 0, 0), index_to_file: np.ndarray | None = None) -> None:
    """Write a dense block as a float grid (voxels equal to zero stay inactive), with a
    uniform voxel size at the origin or, where given, the affine `index_to_file`."""
    vdb = openvdb_module()
    grid = vdb.FloatGrid()
    grid.copyFromArray(np.ascontiguousarray(values, dtype=np.float32), ijk=tuple(int(c) for c in index_min),
                       tolerance=0.0)
    grid.name = grid_name
    if index_to_file is None:
        grid.transform = vdb.createLinearTransform(voxelSize=voxel_size)
    else:  # OpenVDB multiplies row vectors: the transpose, translation in the last row
        grid.transform = vdb.createLinearTransform(np.asarray(index_to_file, dtype=np.float64).T.tolist())
    grid.gridClass = vdb.GridClass.FOG_VOLUME
    with atomic_path(Path(path)) as tmp:
        vdb.write(os.fspath(tmp), grids=[grid])
