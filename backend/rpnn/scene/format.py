"""Read a scene file (docs/scene-format.md) into the backend's types.

The format and its validation are rpnn.scene.schema's (shared with the Blender
add-on); this module turns its dataclasses into numpy arrays, Camera and Sun, and
its errors into RpnnError. Reading VDB files is rpnn.scene.build's job.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..camera import Camera
from ..errors import RpnnError
from ..lights import Sun
from . import schema
from .schema import FORMAT_NAME, FORMAT_VERSION, METHODS, SceneFormatError

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "METHODS", "PhaseSpec", "RenderSettings", "SceneFile", "VolumeSpec",
           "load_scene_file", "parse_scene"]

PhaseSpec = schema.Phase
RenderSettings = schema.Render


@dataclass
class VolumeSpec:
    name: str
    vdb: Path
    grid: str
    index_to_world: np.ndarray
    density: float
    space: str  # "object" | "world": Cycles' Volume render space
    object_to_world: np.ndarray
    albedo: np.ndarray
    phase: PhaseSpec


@dataclass
class SceneFile:
    path: Path | None
    volumes: list[VolumeSpec]
    suns: list[Sun]
    sky_radiance: np.ndarray
    camera: Camera
    render: RenderSettings = field(default_factory=RenderSettings)
    sky_map: Path | None = None  # equirectangular EXR (then sky_radiance is black)
    sky_strength: float = 1.0
    sky_rotation: float = 0.0


def load_scene_file(path: Path) -> SceneFile:
    """Read and validate a scene file; relative VDB paths resolve against its folder."""
    path = Path(path)
    try:
        scene = schema.read_scene(path)
    except SceneFormatError as exc:
        raise RpnnError(exc.problem, exc.fix) from exc
    return _scene_file(scene, path)


def parse_scene(data: Any, path: Path | None = None) -> SceneFile:
    """Validate a decoded scene file; relative VDB paths resolve against `path`'s folder
    (the working directory without one)."""
    try:
        scene = schema.parse_scene(data)
    except SceneFormatError as exc:
        raise RpnnError(exc.problem, exc.fix) from exc
    return _scene_file(scene, path)


def _scene_file(scene: schema.Scene, path: Path | None) -> SceneFile:
    base = path.parent if path is not None else Path.cwd()
    volumes = [_volume(v, i, base) for i, v in enumerate(scene.volumes)]
    sky_map = _resolve(scene.sky.map, base) if scene.sky.map else None
    return SceneFile(path, volumes, [_sun(s) for s in scene.suns], np.array(scene.sky.radiance, dtype=np.float64),
                     _camera(scene.camera), scene.render, sky_map, scene.sky.strength, scene.sky.rotation)


def _resolve(name: str, base: Path) -> Path:
    """A file named in the scene: relative paths resolve against the scene file's folder."""
    path = Path(name)
    return path if path.is_absolute() else base / path


def _volume(volume: schema.Volume, index: int, base: Path) -> VolumeSpec:
    return VolumeSpec(
        name=volume.name or f"volumes[{index}]",
        vdb=_resolve(volume.vdb, base),
        grid=volume.grid,
        index_to_world=np.array(volume.index_to_world, dtype=np.float64),
        density=volume.density,
        space=volume.space,
        object_to_world=np.array(volume.object_to_world, dtype=np.float64),
        albedo=np.array(volume.albedo, dtype=np.float64),
        phase=volume.phase,
    )


def _sun(sun: schema.Sun) -> Sun:
    direction = np.array(sun.direction, dtype=np.float64) / math.hypot(*sun.direction)
    return Sun(direction, np.array(sun.irradiance, dtype=np.float64), sun.angle)


def _camera(camera: schema.Camera) -> Camera:
    return Camera(
        camera_to_world=np.array(camera.camera_to_world, dtype=np.float64),
        projection=camera.projection,
        width=camera.resolution[0],
        height=camera.resolution[1],
        focal_length_mm=camera.focal_length_mm,
        sensor_width_mm=camera.sensor_width_mm,
        sensor_height_mm=camera.sensor_height_mm,
        sensor_fit=camera.sensor_fit,
        shift=tuple(camera.shift),
        ortho_scale=camera.ortho_scale,
        pixel_aspect=tuple(camera.pixel_aspect),
    )
