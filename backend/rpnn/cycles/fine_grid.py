"""Cycles' copy of a scene, with grids of optically thick voxels refined.

Cycles renders a cloud of optically thick voxels brighter than its trilinear density
field, and converges to our path tracer's image as the same field is put on finer
voxels (docs/cycles-reference.md, "Dense voxels"; ours / Cycles 0.896, 0.969, 0.995 on
the held-out cloud at 1x, 2x, 4x). Our renders do not depend on the voxel size, so only
the scene Cycles renders is refined, each halving of the voxel size putting every new
voxel at the trilinear value of the old grid there.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import RpnnError
from ..scene.build import extinction_per_world_unit
from ..scene.format import SceneFile, load_scene_file
from ..volume.grid import refine_trilinear, voxel_size
from ..volume.vdb import VdbGrid, format_bytes, read_float_grid, write_float_grid
from .runner import resolved_scene_json

# The densest voxel's optical thickness (mean free paths across its longest edge) above
# which Cycles' copy is refined: the held-out cloud refined 4x has 2.7 and is within 0.5%.
CYCLES_VOXEL_THICKNESS = 3.0
# Voxels of one refined grid at most (float32: 1 GiB; Blender holds another copy).
MAX_REFINED_VOXELS = 1 << 28


@dataclass
class CyclesGrids:
    scene: SceneFile  # what Cycles renders
    refinements: list[int]  # per volume: how many times its voxel size was halved
    thickness: list[float]  # per volume: its densest voxel's optical thickness in that scene
    warnings: list[str]  # volumes left thicker than asked (the voxel cap)


def refined_grid(grid: VdbGrid, times: int) -> VdbGrid:
    """`grid` with its voxel size halved `times` times, the same trilinear field. The
    block gains a ring of zero voxels first: the field falls to zero over the voxel
    beyond the active box, and the finer grid must hold that ramp too."""
    if times == 0:
        return grid
    values = np.pad(grid.values, 1)
    for _ in range(times):
        values = refine_trilinear(values)
    return VdbGrid(grid.name, values, (np.asarray(grid.index_min) - 1) * 2 ** times,
                   grid.index_to_file @ _shrink(times))


def _shrink(times: int) -> np.ndarray:
    """New index coordinates to old ones: a refined voxel i sits at old index i / 2^times."""
    return np.diag([0.5 ** times] * 3 + [1.0])


def refinements_needed(shape: tuple[int, ...], thickness: float, target: float) -> tuple[int, bool]:
    """The halvings that bring a voxel's optical thickness to `target` or below, and
    whether the voxel cap (MAX_REFINED_VOXELS) held them back."""
    wanted = 0 if thickness <= target else math.ceil(math.log2(thickness / target))
    times = wanted
    while times > 0 and math.prod((n + 1) * 2 ** times + 1 for n in shape) > MAX_REFINED_VOXELS:
        times -= 1
    return times, times < wanted


def refined_for_cycles(scene_file: SceneFile, folder: Path, target: float = CYCLES_VOXEL_THICKNESS) -> CyclesGrids:
    """The scene with each volume whose densest voxel is thicker than `target` mean free
    paths on a refined grid written to `folder` (a scene file there too); the scene
    itself where none is. `target` inf leaves every grid as it is."""
    if not target > 0.0:
        raise RpnnError(f"the Cycles voxel thickness is {target:g}", "use a number of mean free paths > 0 (inf: off)")
    if scene_file.path is None:
        raise RpnnError("the scene was not read from a file", "load it with load_scene_file")
    data = resolved_scene_json(scene_file)
    Path(folder).mkdir(parents=True, exist_ok=True)
    refinements, thickness, warnings = [], [], []
    for index, spec in enumerate(scene_file.volumes):
        grid = read_float_grid(spec.vdb, spec.grid, field=f"volumes[{index}].vdb")
        peak = float(grid.values.max()) * extinction_per_world_unit(spec) * voxel_size(spec.index_to_world)
        times, capped = refinements_needed(grid.values.shape, peak, target)
        if capped:
            warnings.append(f"volume '{spec.name}': Cycles renders its grid refined {2 ** times}x, "
                            f"{peak / 2 ** times:.3g} mean free paths per voxel (asked {target:g}): a finer grid "
                            f"would exceed {format_bytes(4 * MAX_REFINED_VOXELS)}; Cycles reads it brighter")
        if times:
            fine = refined_grid(grid, times)
            path = Path(folder) / f"volume_{index}_refined{2 ** times}.vdb"
            write_float_grid(path, spec.grid, fine.values, index_min=fine.index_min, index_to_file=fine.index_to_file)
            data["volumes"][index]["vdb"] = str(path.resolve())
            data["volumes"][index]["index_to_world"] = (spec.index_to_world @ _shrink(times)).tolist()
        refinements.append(times)
        thickness.append(peak / 2 ** times)
    if not any(refinements):
        return CyclesGrids(scene_file, refinements, thickness, warnings)
    path = Path(folder) / "cycles_scene.json"
    path.write_text(json.dumps(data))
    return CyclesGrids(load_scene_file(path), refinements, thickness, warnings)
