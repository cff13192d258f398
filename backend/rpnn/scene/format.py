"""Parse and validate the scene file (JSON), documented field by field in docs/scene-format.md.

Validation happens here, once: every error names the field (`volumes[0].density`)
and the fix. The result holds plain values; reading VDB files is rpnn.scene.build's job.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..camera import Camera
from ..errors import RpnnError
from ..lights import Sun

FORMAT_NAME = "rpnn-scene"
FORMAT_VERSION = 1
METHODS = ("path_trace", "rpnn")


@dataclass
class PhaseSpec:
    type: str  # "henyey_greenstein" | "mie"
    g: float = 0.0
    diameter_um: float = 0.0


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
class RenderSettings:
    method: str = "path_trace"
    samples: int = 16
    seed: int = 0
    max_bounces: int = 128


@dataclass
class SceneFile:
    path: Path | None
    volumes: list[VolumeSpec]
    suns: list[Sun]
    sky_radiance: np.ndarray
    camera: Camera
    render: RenderSettings = field(default_factory=RenderSettings)


class _Reader:
    """Typed field access with errors that name the field's path."""

    def __init__(self, data: Any, where: str) -> None:
        self.data = data
        self.where = where

    def _name(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def has(self, key: str) -> bool:
        return key in self.data

    def get(self, key: str, default: Any = ...) -> Any:
        if key not in self.data:
            if default is ...:
                raise RpnnError(f"scene file: required field '{self._name(key)}' is missing",
                                "add it; see docs/scene-format.md")
            return default
        return self.data[key]

    def obj(self, key: str) -> "_Reader":
        value = self.get(key)
        if not isinstance(value, dict):
            raise RpnnError(f"scene file: '{self._name(key)}' must be an object", "see docs/scene-format.md")
        return _Reader(value, self._name(key))

    def objects(self, key: str, default: Any = ...) -> list["_Reader"]:
        value = self.get(key, default)
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise RpnnError(f"scene file: '{self._name(key)}' must be a list of objects", "see docs/scene-format.md")
        return [_Reader(v, f"{self._name(key)}[{i}]") for i, v in enumerate(value)]

    def string(self, key: str, default: Any = ..., choices: tuple[str, ...] | None = None) -> str:
        value = self.get(key, default)
        if not isinstance(value, str):
            raise RpnnError(f"scene file: '{self._name(key)}' must be a string", "see docs/scene-format.md")
        if choices is not None and value not in choices:
            raise RpnnError(f"scene file: '{self._name(key)}' is '{value}'", f"use one of: {', '.join(choices)}")
        return value

    def number(self, key: str, default: Any = ..., minimum: float | None = None, exclusive: bool = False,
               maximum: float | None = None) -> float:
        value = self.get(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise RpnnError(f"scene file: '{self._name(key)}' must be a finite number (got {value!r})",
                            "see docs/scene-format.md")
        if minimum is not None and (value < minimum or (exclusive and value == minimum)):
            relation = ">" if exclusive else ">="
            raise RpnnError(f"scene file: '{self._name(key)}' is {value}, it must be {relation} {minimum}",
                            "fix the value")
        if maximum is not None and value > maximum:
            raise RpnnError(f"scene file: '{self._name(key)}' is {value}, it must be <= {maximum}", "fix the value")
        return float(value)

    def integer(self, key: str, default: Any = ..., minimum: int | None = None) -> int:
        value = self.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise RpnnError(f"scene file: '{self._name(key)}' must be an integer (got {value!r})",
                            "see docs/scene-format.md")
        if minimum is not None and value < minimum:
            raise RpnnError(f"scene file: '{self._name(key)}' is {value}, it must be >= {minimum}", "fix the value")
        return value

    def vector(self, key: str, size: int, default: Any = ..., nonnegative: bool = False) -> np.ndarray:
        value = self.get(key, default)
        try:
            array = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            array = np.zeros(0)
        if array.shape != (size,) or not np.all(np.isfinite(array)):
            raise RpnnError(f"scene file: '{self._name(key)}' must be a list of {size} finite numbers (got {value!r})",
                            "see docs/scene-format.md")
        if nonnegative and np.any(array < 0.0):
            raise RpnnError(f"scene file: '{self._name(key)}' has negative components ({value!r})",
                            "use values >= 0")
        return array

    def matrix(self, key: str, default: Any = ...) -> np.ndarray:
        value = self.get(key, default)
        try:
            array = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            array = np.zeros(0)
        if array.shape != (4, 4) or not np.all(np.isfinite(array)):
            raise RpnnError(f"scene file: '{self._name(key)}' must be a 4x4 matrix as 4 rows of 4 numbers",
                            "write the matrix row by row (Blender's Matrix rows)")
        if not np.allclose(array[3], [0.0, 0.0, 0.0, 1.0]):
            raise RpnnError(f"scene file: '{self._name(key)}' is not affine (last row {array[3].tolist()})",
                            "the last row must be [0, 0, 0, 1]")
        if abs(np.linalg.det(array[:3, :3])) < 1e-12:
            raise RpnnError(f"scene file: '{self._name(key)}' is singular (zero scale?)",
                            "give the object a nonzero scale")
        return array


def load_scene_file(path: Path) -> SceneFile:
    """Read and validate a scene file; relative VDB paths resolve against its folder."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise RpnnError(f"cannot read scene file '{path}': {exc.strerror}", "check the path") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RpnnError(f"scene file '{path}' is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}",
                        "fix the JSON syntax") from exc
    return parse_scene(data, path)


def parse_scene(data: Any, path: Path | None = None) -> SceneFile:
    if not isinstance(data, dict):
        raise RpnnError("scene file: the top level must be a JSON object", "see docs/scene-format.md")
    root = _Reader(data, "")
    if root.get("format", None) != FORMAT_NAME:
        raise RpnnError(f"scene file: 'format' is {root.get('format', None)!r}, expected '{FORMAT_NAME}'",
                        "this is not an RPNN scene file; export one with the Blender add-on")
    version = root.get("version", None)
    if version != FORMAT_VERSION:
        raise RpnnError(f"scene file: unknown version {version!r} (this backend reads version {FORMAT_VERSION})",
                        "re-export the scene with a matching add-on, or update the backend")
    base = path.parent if path is not None else Path.cwd()
    volumes = [_volume(v, base) for v in root.objects("volumes")]
    if not volumes:
        raise RpnnError("scene file: 'volumes' is empty: there is nothing to render",
                        "add at least one volume object to the scene")
    suns = [_sun(s) for s in root.objects("suns", [])]
    sky = root.obj("sky").vector("radiance", 3, nonnegative=True) if root.has("sky") else np.zeros(3)
    camera = _camera(root.obj("camera"))
    render = _render(root.obj("render")) if root.has("render") else RenderSettings()
    return SceneFile(path, volumes, suns, sky, camera, render)


def _volume(r: _Reader, base: Path) -> VolumeSpec:
    vdb = Path(r.string("vdb"))
    if not vdb.is_absolute():
        vdb = base / vdb
    phase_reader = r.obj("phase") if r.has("phase") else _Reader({"type": "henyey_greenstein", "g": 0.0},
                                                                  f"{r.where}.phase")
    kind = phase_reader.string("type", choices=("henyey_greenstein", "mie"))
    if kind == "mie":
        phase = PhaseSpec(kind, diameter_um=phase_reader.number("diameter_um", minimum=0.0, exclusive=True))
    else:
        phase = PhaseSpec(kind, g=phase_reader.number("g", minimum=-0.999, maximum=0.999))
    space = r.string("space", "object", choices=("object", "world"))
    return VolumeSpec(
        name=r.string("name", r.where),
        vdb=vdb,
        grid=r.string("grid", "density"),
        index_to_world=r.matrix("index_to_world"),
        density=r.number("density", minimum=0.0),
        space=space,
        object_to_world=r.matrix("object_to_world", np.eye(4).tolist()),
        albedo=r.vector("albedo", 3, nonnegative=True),
        phase=phase,
    )


def _sun(r: _Reader) -> Sun:
    direction = r.vector("direction", 3)
    length = float(np.linalg.norm(direction))
    if length < 1e-9:
        raise RpnnError(f"scene file: '{r.where}.direction' has zero length",
                        "give the direction the light travels, e.g. [0, 0, -1] for a sun straight overhead")
    return Sun(direction / length, r.vector("irradiance", 3, nonnegative=True),
               r.number("angle", 0.0, minimum=0.0, maximum=math.pi))


def _camera(r: _Reader) -> Camera:
    projection = r.string("projection", choices=("perspective", "orthographic"))
    resolution = r.get("resolution")
    if (not isinstance(resolution, list) or len(resolution) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in resolution)):
        raise RpnnError(f"scene file: '{r.where}.resolution' must be [width, height] in whole pixels",
                        "e.g. [128, 128]")
    if min(resolution) < 1:
        raise RpnnError(f"scene file: '{r.where}.resolution' is {resolution}: zero resolution",
                        "width and height must be at least 1 pixel")
    matrix = r.matrix("camera_to_world")
    return Camera(
        camera_to_world=matrix,
        projection=projection,
        width=resolution[0],
        height=resolution[1],
        focal_length_mm=r.number("focal_length_mm", 50.0, minimum=0.0, exclusive=True),
        sensor_width_mm=r.number("sensor_width_mm", 36.0, minimum=0.0, exclusive=True),
        sensor_height_mm=r.number("sensor_height_mm", 24.0, minimum=0.0, exclusive=True),
        sensor_fit=r.string("sensor_fit", "auto", choices=("auto", "horizontal", "vertical")),
        shift=tuple(r.vector("shift", 2, [0.0, 0.0])),
        ortho_scale=r.number("ortho_scale", 1.0, minimum=0.0, exclusive=True),
        pixel_aspect=tuple(r.vector("pixel_aspect", 2, [1.0, 1.0])),
    )


def _render(r: _Reader) -> RenderSettings:
    return RenderSettings(
        method=r.string("method", "path_trace", choices=METHODS),
        samples=r.integer("samples", 16, minimum=1),
        seed=r.integer("seed", 0, minimum=0),
        max_bounces=r.integer("max_bounces", 128, minimum=0),
    )
