"""Scene file -> what the tracer needs: media with their grids loaded, packed lights.

This is where Cycles' density semantics live: extinction per world unit at grid
value 1 is the Principled Volume `Density` times, in object space (Blender's
default `volume.render.space`), Cycles' object factor 1 / |M (1,1,1)/sqrt(3)| of the
object's 3x3 matrix M (scene/object.cpp, `object_volume_density`): a uniformly
scaled object keeps its optical depth. The image and every grid's dense copy are
checked against a memory limit before they are allocated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import torch

from ..camera import Camera
from ..environment import EnvironmentMap, environment_bytes, load_environment_map, pack_environment
from ..lights import pack_suns
from ..phase import henyey_greenstein, mie_fit
from ..volume.grid import Medium
from ..errors import RpnnError
from ..volume.vdb import BYTES_PER_VOXEL, format_bytes, read_float_grid
from .format import PhaseSpec, SceneFile, VolumeSpec
from .schema import MAX_LIGHT


def object_space_density_factor(object_to_world: np.ndarray) -> float:
    unit = np.ones(3) / math.sqrt(3.0)
    return 1.0 / float(np.linalg.norm(np.asarray(object_to_world)[:3, :3] @ unit))


def extinction_per_world_unit(spec: VolumeSpec) -> float:
    factor = object_space_density_factor(spec.object_to_world) if spec.space == "object" else 1.0
    return spec.density * factor


def phase_parameters(phase: PhaseSpec) -> np.ndarray:
    return mie_fit(phase.diameter_um) if phase.type == "mie" else henyey_greenstein(phase.g)


# Peak bytes per pixel of a render and its preview, by method: about twice those
# measured (docs/input-and-limits.md, "Memory budget").
BYTES_PER_PIXEL = {"path_trace": 256, "rpnn": 1536, "auto": 1536}  # auto may choose the RPNN
# Largest condition number of a grid's index-to-world matrix: scale ratios up to 10^12,
# far beyond any exported volume, with float64 steps still accurate.
MAX_CONDITION = 1e12
MEMORY_FIX = "lower the resolution, crop the volume to where it has density, or raise the limit with --max-memory GIB"


def available_memory() -> int | None:
    """MemAvailable of /proc/meminfo in bytes (None where there is no such file)."""
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def memory_limit(max_memory_gib: float | None = None) -> int | None:
    """The byte budget of one render: `max_memory_gib` GiB if given, else the memory
    available now (None: unknown, no limit)."""
    return int(max_memory_gib * 2**30) if max_memory_gib is not None else available_memory()


def check_image_memory(camera: Camera | None, limit: int | None, method: str = "path_trace") -> int:
    """The bytes a render of `camera`'s image by `method` needs; refused over `limit`."""
    if camera is None:
        return 0
    needed = camera.width * camera.height * BYTES_PER_PIXEL[method]
    if limit is not None and needed > limit:
        raise RpnnError(f"camera.resolution: a {camera.width}x{camera.height} image needs about "
                        f"{format_bytes(needed)} while rendering, over the memory limit of {format_bytes(limit)}",
                        MEMORY_FIX)
    return needed


def check_transform(index_to_world: np.ndarray, index: int) -> None:
    """Refuse an index-to-world matrix too ill-conditioned to invert: the tracer steps
    through the grid in its inverse, which extreme shear or scale ratios turn into
    overflowing or NaN steps (a render that never ends)."""
    linear = np.asarray(index_to_world, dtype=np.float64)[:3, :3]
    with np.errstate(all="ignore"):
        condition = float(np.linalg.cond(linear)) if np.isfinite(linear).all() else math.inf
    if not condition <= MAX_CONDITION:
        raise RpnnError(f"volumes[{index}].index_to_world is too skewed to invert (condition number {condition:.3g}, "
                        f"at most {MAX_CONDITION:.0e})", "give the grid a transform without extreme shear or scale "
                                                         "ratios (re-export the volume)")


def load_medium(spec: VolumeSpec, index: int, device: str | torch.device = "cpu",
                max_bytes: int | None = None) -> Medium:
    """The medium of volume `index`; its grid's dense copy may take at most `max_bytes`."""
    check_transform(spec.index_to_world, index)
    grid = read_float_grid(spec.vdb, spec.grid, field=f"volumes[{index}].vdb", max_bytes=max_bytes,
                           budget_fix=MEMORY_FIX)
    return Medium(
        name=spec.name,
        values=torch.from_numpy(grid.values).to(device),
        index_min=grid.index_min,
        index_to_world=spec.index_to_world,
        extinction=extinction_per_world_unit(spec),
        albedo=spec.albedo,
        phase=phase_parameters(spec.phase),
    )


@dataclass
class RenderScene:
    """Everything a render or an L_i query reads, loaded once."""

    media: list[Medium]
    suns: np.ndarray  # packed rows, see rpnn.lights
    sky: np.ndarray  # RGB radiance of a uniform sky (black with a map)
    camera: Camera
    environment: EnvironmentMap | None = None  # the sky as a map

    def kernel_arguments(self) -> tuple:
        """(values, majorants, rows, suns, sky) as the numba kernels take them."""
        # Tuples, not numba typed Lists: a typed List's getitem increments a shared
        # reference count atomically, which on the tracer's per-segment lookups cost more
        # than the tracking itself and made two threads slower than one.
        values = tuple(m.values.cpu().numpy() for m in self.media)
        majorants = tuple(m.majorant.cpu().numpy() for m in self.media)
        rows = np.array([m.packed() for m in self.media]).reshape(len(self.media), -1)
        return values, majorants, rows, self.suns, self.packed_sky

    @cached_property
    def packed_sky(self) -> np.ndarray:
        """The sky as the kernels take it (rpnn.environment), packed once."""
        return pack_environment(self.sky, self.environment)


def build_render_scene(scene: SceneFile, device: str | torch.device = "cpu",
                       max_memory_gib: float | None = None, method: str = "path_trace") -> RenderScene:
    """Load every volume of `scene` and its sky map; the image rendered by `method`, the
    grids and the map together must fit in memory_limit(max_memory_gib)."""
    limit = memory_limit(max_memory_gib)
    remaining = None if limit is None else limit - check_image_memory(scene.camera, limit, method)
    environment = None
    if scene.sky_map is not None:
        environment = load_environment_map(scene.sky_map, scene.sky_strength, scene.sky_rotation, MAX_LIGHT,
                                           remaining, MEMORY_FIX)
        if remaining is not None:
            remaining -= environment_bytes(*environment.pixels.shape[1::-1])
    media = []
    for i, spec in enumerate(scene.volumes):
        media.append(load_medium(spec, i, device, remaining))
        if remaining is not None:
            remaining -= media[-1].values.numel() * BYTES_PER_VOXEL
    return RenderScene(media, pack_suns(scene.suns), scene.sky_radiance, scene.camera, environment)
