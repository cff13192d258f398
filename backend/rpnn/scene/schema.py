"""The scene file format (`rpnn-scene`): every field, its default and its range, defined once.

Standard library only, so that Blender's Python imports it without the backend: the
add-on's writer (through the link rpnn_addon/scene_schema.py), the backend's reader
(rpnn.scene.format) and the Cycles reference builder all use this file.
docs/scene-format.md documents every field; a test keeps the two equal.
"""

from __future__ import annotations

import dataclasses
import difflib
import errno
import json
import math
import os
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

FORMAT_NAME = "rpnn-scene"
FORMAT_VERSION = 2
# The oldest version read: version 2 added sky.map, sky.strength and sky.rotation. The
# method "auto" is the default of both versions.
OLDEST_VERSION = 1
METHODS = ("auto", "path_trace", "rpnn")
DEFAULT_MAX_BOUNCES = 256

# The tracing kernels take seeds as int64 (then reinterpret them as uint64).
MAX_SEED = 2**63 - 1
# Sample and bounce counts: far beyond any render, and sample index x paths per sample stays within int64.
MAX_COUNT = 2**31 - 1
# Blender's own limit; it also keeps a pixel's index below 2^32, the width of its field in the RNG's stream id.
MAX_RESOLUTION = 65536
# W/m^2 and W/(m^2 sr), per channel, summed over the suns and the sky. A sample adds at most
# (max_bounces + 1) x 2 (sun cap weight) x 4.8e5 /sr (phase peak: HG at |g| = 0.999, x3 for Mie's
# Draine lobe) x the light, as throughput <= 1 when albedo <= 1: with 2^31 bounces that is 2.1e15 x
# 1e20 = 2.1e35, a factor 1600 below float32's 3.4e38, the EXR's channel type.
MAX_LIGHT = 1e20
# World units, for matrix entries: keeps products of coordinates (and determinants) finite in float64.
MAX_COORDINATE = 1e15
# A scene file is a few kB; anything larger is not one.
MAX_FILE_BYTES = 64 << 20

DOC = "see docs/scene-format.md"
IDENTITY = ((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0))


class SceneFormatError(ValueError):
    """A scene file (or a scene about to be written) breaks the format: `problem` names the
    field, `fix` says what to do."""

    def __init__(self, problem: str, fix: str = DOC) -> None:
        self.problem = problem
        self.fix = fix
        super().__init__(f"{problem}\n  fix: {fix}")


def _fail(where: str, problem: str, fix: str = DOC):
    raise SceneFormatError(f"scene file: '{where}' {problem}", fix)


def _shown(value: Any) -> str:
    text = json.dumps(value) if isinstance(value, (list, dict, str)) else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _number_text(x: float) -> str:
    special = {MAX_SEED: "2^63 - 1", MAX_COUNT: "2^31 - 1", math.pi: "π", 2 * math.pi: "2π", -2 * math.pi: "-2π"}
    if x in special and not isinstance(x, bool):
        return special[x]
    if isinstance(x, float) and abs(x) >= 1e6:
        return f"{x:.0e}".replace("e+", "e")
    if isinstance(x, float) and x.is_integer():
        return str(int(x))
    return str(x)


# Kinds of values: each checks and converts a JSON value, and describes its range for the docs.

@dataclass(frozen=True)
class Number:
    minimum: float | None = None
    maximum: float | None = None
    above: bool = False  # the minimum itself is excluded

    def parse(self, value: Any, where: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            _fail(where, f"must be a number (got {_shown(value)})")
        try:
            x = float(value)
        except OverflowError:
            x = math.inf
        if math.isnan(x):
            _fail(where, "is NaN", f"write a finite number{self._phrase()}")
        if math.isinf(x):
            _fail(where, f"is infinite ({_shown(value)})", f"write a finite number{self._phrase()}")
        if self.minimum is not None and (x < self.minimum or (self.above and x == self.minimum)):
            _fail(where, f"is {x}, it must be {'>' if self.above else '>='} {_number_text(self.minimum)}",
                  f"use a value{self._phrase()}")
        if self.maximum is not None and x > self.maximum:
            _fail(where, f"is {x}, it must be <= {_number_text(self.maximum)}", f"use a value{self._phrase()}")
        return x

    def _phrase(self) -> str:
        text = self.range_text()
        return "" if text == "any" else f" in {text}" if text[0] in "[(" else f" {text}"

    def range_text(self) -> str:
        if self.minimum is None and self.maximum is None:
            return "any"
        if self.maximum is None:
            return f"{'>' if self.above else '>='} {_number_text(self.minimum)}"
        low = "(" if self.above else "["
        return f"{low}{_number_text(self.minimum)}, {_number_text(self.maximum)}]"

    def dump(self, value: Any) -> Any:
        return value


@dataclass(frozen=True)
class Integer:
    minimum: int
    maximum: int

    def parse(self, value: Any, where: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            _fail(where, f"must be a whole number (got {_shown(value)})")
        if not self.minimum <= value <= self.maximum:
            _fail(where, f"is {value}, it must be in {self.range_text()}", f"use a whole number in {self.range_text()}")
        return value

    def range_text(self) -> str:
        if self.minimum == self.maximum:
            return _number_text(self.minimum)
        return f"[{_number_text(self.minimum)}, {_number_text(self.maximum)}]"

    def dump(self, value: Any) -> Any:
        return value


@dataclass(frozen=True)
class Text:
    choices: tuple[str, ...] | None = None
    nonempty: bool = False

    def parse(self, value: Any, where: str) -> str:
        if not isinstance(value, str):
            _fail(where, f"must be a string (got {_shown(value)})")
        if self.choices is not None and value not in self.choices:
            _fail(where, f"is '{value}'", f"use one of: {', '.join(self.choices)}")
        if self.nonempty and not value:
            _fail(where, "is empty", "give a name or path")
        if "\0" in value:
            _fail(where, "contains a NUL character", "remove it")
        return value

    def range_text(self) -> str:
        if self.choices is None:
            return "nonempty string" if self.nonempty else "string"
        return ", ".join(f'"{c}"' for c in self.choices)

    def dump(self, value: Any) -> Any:
        return value


@dataclass(frozen=True)
class Vector:
    size: int
    element: Number | Integer

    def parse(self, value: Any, where: str) -> tuple:
        if not isinstance(value, list) or len(value) != self.size:
            _fail(where, f"must be a list of {self.size} numbers (got {_shown(value)})")
        return tuple(self.element.parse(v, f"{where}[{i}]") for i, v in enumerate(value))

    def range_text(self) -> str:
        each = self.element.range_text()
        if each == "any":
            return f"{self.size} numbers"
        return f"{self.size} numbers, each {'in ' if each[0] in '[(' else ''}{each}"

    def dump(self, value: Any) -> Any:
        return list(value)


@dataclass(frozen=True)
class Resolution:
    def parse(self, value: Any, where: str) -> tuple[int, int]:
        if (not isinstance(value, list) or len(value) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)):
            _fail(where, f"must be [width, height] in whole pixels (got {_shown(value)})", "e.g. [128, 128]")
        if min(value) < 1:
            _fail(where, f"is {value}: zero resolution", "width and height must be at least 1 pixel")
        if max(value) > MAX_RESOLUTION:
            _fail(where, f"is {value}, larger than {MAX_RESOLUTION} pixels (Blender's limit)",
                  "lower the resolution")
        return value[0], value[1]

    def range_text(self) -> str:
        return f"2 whole numbers, each in [1, {MAX_RESOLUTION}]"

    def dump(self, value: Any) -> Any:
        return list(value)


@dataclass(frozen=True)
class Matrix:
    """4x4 affine and invertible, as 4 rows of 4 numbers."""

    def parse(self, value: Any, where: str) -> tuple:
        if not isinstance(value, list) or len(value) != 4 or not all(isinstance(r, list) and len(r) == 4
                                                                       for r in value):
            _fail(where, f"must be a 4x4 matrix as 4 rows of 4 numbers (got {_shown(value)})",
                  "write the matrix row by row (Blender's Matrix rows)")
        entry = Number(-MAX_COORDINATE, MAX_COORDINATE)
        rows = tuple(tuple(entry.parse(v, f"{where}[{i}][{j}]") for j, v in enumerate(row))
                     for i, row in enumerate(value))
        if any(abs(a - b) > 1e-6 for a, b in zip(rows[3], (0.0, 0.0, 0.0, 1.0))):
            _fail(where, f"is not affine (last row {list(rows[3])})", "the last row must be [0, 0, 0, 1]")
        columns = [[rows[i][j] for i in range(3)] for j in range(3)]
        scale = math.prod(math.hypot(*c) for c in columns)
        if scale == 0.0 or abs(_det3(columns)) < 1e-9 * scale:
            _fail(where, "is singular (a zero or degenerate scale)", "give the object a nonzero scale on every axis")
        return rows

    def range_text(self) -> str:
        return f"affine, invertible, entries within ±{_number_text(MAX_COORDINATE)}"

    def dump(self, value: Any) -> Any:
        return [list(row) for row in value]


def matrix(rows: Any) -> tuple:
    """Any 4x4 given row by row (a Blender Matrix, nested lists, a numpy array) as the
    format holds it: 4 tuples of 4 floats."""
    return tuple(tuple(float(v) for v in row) for row in rows)


def _det3(c: list[list[float]]) -> float:
    return (c[0][0] * (c[1][1] * c[2][2] - c[1][2] * c[2][1]) - c[1][0] * (c[0][1] * c[2][2] - c[0][2] * c[2][1])
            + c[2][0] * (c[0][1] * c[1][2] - c[0][2] * c[1][1]))


@dataclass(frozen=True)
class Nested:
    cls: type

    def parse(self, value: Any, where: str) -> Any:
        return _parse_object(self.cls, value, where)

    def range_text(self) -> str:
        return "object"

    def dump(self, value: Any) -> Any:
        return to_dict(value)


@dataclass(frozen=True)
class Many:
    cls: type
    minimum: int = 0

    def parse(self, value: Any, where: str) -> list:
        if not isinstance(value, list):
            _fail(where, f"must be a list of objects (got {_shown(value)})")
        if len(value) < self.minimum:
            _fail(where, "is empty: there is nothing to render", "add at least one volume object to the scene")
        return [_parse_object(self.cls, v, f"{where}[{i}]") for i, v in enumerate(value)]

    def range_text(self) -> str:
        return f"list, ≥ {self.minimum} item{'s' * (self.minimum != 1)}" if self.minimum else "list"

    def dump(self, value: Any) -> Any:
        return [to_dict(v) for v in value]


def _spec(kind: Any, default: Any = dataclasses.MISSING, *, factory: Any = dataclasses.MISSING,
          default_text: str | None = None, range_text: str | None = None) -> Any:
    """A dataclass field with its kind; `default_text` and `range_text` are how the docs
    state the default and the range where the kind alone does not say it."""
    metadata = {"kind": kind, "default_text": default_text, "range_text": range_text}
    if factory is not dataclasses.MISSING:
        return field(default_factory=factory, metadata=metadata)
    return field(default=default, metadata=metadata)


# The format. Field order is the order in the written file; SECTION is the field's path in docs/scene-format.md.

@dataclass(kw_only=True)
class Phase:
    SECTION = "volumes[i].phase"
    # The fields each phase type takes (besides `type`), and which of them it requires.
    VARIANTS = {"henyey_greenstein": (("g",), ()), "mie": (("diameter_um",), ("diameter_um",))}

    type: str = _spec(Text(tuple(VARIANTS)), default_text="required")
    g: float = _spec(Number(-0.999, 0.999), 0.0)
    diameter_um: float = _spec(Number(0.0, above=True), 0.0, default_text="required (Mie)")


@dataclass(kw_only=True)
class Volume:
    SECTION = "volumes[i]"
    name: str = _spec(Text(), "")
    vdb: str = _spec(Text(nonempty=True))
    grid: str = _spec(Text(nonempty=True), "density")
    index_to_world: tuple = _spec(Matrix())
    object_to_world: tuple = _spec(Matrix(), IDENTITY, default_text="identity")
    density: float = _spec(Number(0.0))
    space: str = _spec(Text(("object", "world")), "object")
    albedo: tuple = _spec(Vector(3, Number(0.0, 1.0)))
    phase: Phase = _spec(Nested(Phase), factory=lambda: Phase(type="henyey_greenstein"), default_text="HG, g = 0")


@dataclass(kw_only=True)
class Sun:
    SECTION = "suns[i]"
    direction: tuple = _spec(Vector(3, Number()), range_text="3 numbers, not all 0")
    irradiance: tuple = _spec(Vector(3, Number(0.0, MAX_LIGHT)))
    angle: float = _spec(Number(0.0, math.pi), 0.0)

    def check(self, where: str) -> None:
        if math.hypot(*self.direction) == 0.0:
            _fail(f"{where}.direction", "has zero length",
                  "give the direction the light travels, e.g. [0, 0, -1] for a sun straight overhead")


@dataclass(kw_only=True)
class Sky:
    SECTION = "sky"
    radiance: tuple = _spec(Vector(3, Number(0.0, MAX_LIGHT)), (0.0, 0.0, 0.0))
    map: str = _spec(Text(), "", default_text="none")
    strength: float = _spec(Number(0.0, MAX_LIGHT), 1.0)
    rotation: float = _spec(Number(-2 * math.pi, 2 * math.pi), 0.0)

    def check(self, where: str) -> None:
        if self.map and max(self.radiance) > 0.0:
            _fail(f"{where}.map", "is given with a nonzero sky.radiance: the sky is one or the other",
                  "remove sky.radiance (the map is the sky), or remove sky.map for a uniform sky")
        if not self.map and (self.strength != 1.0 or self.rotation != 0.0):
            _fail(f"{where}.{'strength' if self.strength != 1.0 else 'rotation'}", "applies to sky.map, which is not "
                  "given", "add sky.map (an equirectangular EXR), or scale sky.radiance instead")


@dataclass(kw_only=True)
class Camera:
    SECTION = "camera"
    projection: str = _spec(Text(("perspective", "orthographic")))
    camera_to_world: tuple = _spec(Matrix())
    # Lens, sensor and pixel aspect take Blender's own lower limits (and pixel aspect its upper one), so
    # the view plane's size, sensor / lens x shift, stays finite.
    focal_length_mm: float = _spec(Number(1.0, MAX_COORDINATE), 50.0)
    sensor_width_mm: float = _spec(Number(1.0, MAX_COORDINATE), 36.0)
    sensor_height_mm: float = _spec(Number(1.0, MAX_COORDINATE), 24.0)
    sensor_fit: str = _spec(Text(("auto", "horizontal", "vertical")), "auto")
    shift: tuple = _spec(Vector(2, Number(-MAX_COORDINATE, MAX_COORDINATE)), (0.0, 0.0))
    ortho_scale: float = _spec(Number(0.0, MAX_COORDINATE, above=True), 1.0)
    resolution: tuple = _spec(Resolution())
    pixel_aspect: tuple = _spec(Vector(2, Number(1.0, 200.0)), (1.0, 1.0))


@dataclass(kw_only=True)
class Render:
    SECTION = "render"
    method: str = _spec(Text(METHODS), "auto")
    samples: int = _spec(Integer(1, MAX_COUNT), 16)
    seed: int = _spec(Integer(0, MAX_SEED), 0)
    max_bounces: int = _spec(Integer(0, MAX_COUNT), DEFAULT_MAX_BOUNCES)


@dataclass(kw_only=True)
class Scene:
    SECTION = ""
    # A file must state both (parse_scene checks them first); code constructing a Scene need not.
    format: str = _spec(Text((FORMAT_NAME,)), FORMAT_NAME, default_text="required")
    version: int = _spec(Integer(OLDEST_VERSION, FORMAT_VERSION), FORMAT_VERSION, default_text="required")
    volumes: list = _spec(Many(Volume, minimum=1))
    suns: list = _spec(Many(Sun), factory=list, default_text="none")
    sky: Sky = _spec(Nested(Sky), factory=Sky, default_text="black")
    camera: Camera = _spec(Nested(Camera))
    render: Render = _spec(Nested(Render), factory=Render, default_text="defaults below")

    def check(self, where: str) -> None:
        if self.version < 2 and self.sky != Sky(radiance=self.sky.radiance):
            raise SceneFormatError("scene file: 'sky.map', 'sky.strength' and 'sky.rotation' need version 2 of the "
                                   f"format (the file says version {self.version})", "set \"version\": 2")
        for channel, name in enumerate("RGB"):
            total = sum(s.irradiance[channel] for s in self.suns) + self.sky.radiance[channel]
            if total > MAX_LIGHT:
                raise SceneFormatError(
                    f"scene file: the suns' irradiance plus the sky's radiance is {total:g} in {name}, more than "
                    f"{_number_text(MAX_LIGHT)}, where a render could overflow float32",
                    "scale the lights down (Earth's sun gives about 1000 W/m²) and the image up afterwards")


CLASSES = (Scene, Volume, Phase, Sun, Sky, Camera, Render)


def _keys(cls: type, data: dict) -> tuple[list[str], list[str]]:
    """(allowed, required) field names of `cls` for this object."""
    names = [f.name for f in dataclasses.fields(cls)]
    required = [f.name for f in dataclasses.fields(cls)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    if cls is Phase:
        extra, needed = Phase.VARIANTS.get(data.get("type"), ((), ()))
        return ["type", *extra], ["type", *needed]
    return names, required


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _parse_object(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        _fail(where, f"must be an object (got {_shown(data)})")
    if cls is Phase:  # the type decides which fields are known
        if "type" not in data:
            raise SceneFormatError(f"scene file: required field '{_join(where, 'type')}' is missing",
                                   f"add it: one of {', '.join(Phase.VARIANTS)}")
        Text(tuple(Phase.VARIANTS)).parse(data["type"], _join(where, "type"))
    allowed, required = _keys(cls, data)
    for key in data:
        if key not in allowed:
            close = difflib.get_close_matches(key, allowed, n=1, cutoff=0.6)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise SceneFormatError(f"scene file: unknown field '{_join(where, key)}'",
                                   f"{hint}'{where or 'the top level'}' takes: {', '.join(allowed)}")
    values = {}
    for f in dataclasses.fields(cls):
        if f.name in data and f.name in allowed:
            values[f.name] = f.metadata["kind"].parse(data[f.name], _join(where, f.name))
        elif f.name in required:
            raise SceneFormatError(f"scene file: required field '{_join(where, f.name)}' is missing",
                                   f"add it; {DOC}")
    obj = cls(**values)
    if hasattr(obj, "check"):
        obj.check(where)
    return obj


def parse_scene(data: Any) -> Scene:
    """Validate a decoded scene file (JSON value) into a Scene."""
    if not isinstance(data, dict):
        raise SceneFormatError("scene file: the top level must be a JSON object", DOC)
    if data.get("format") != FORMAT_NAME:
        raise SceneFormatError(f"scene file: 'format' is {_shown(data.get('format'))}, expected '{FORMAT_NAME}'",
                               "this is not an RPNN scene file; export one with the Blender add-on")
    version = data.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or not OLDEST_VERSION <= version <= FORMAT_VERSION:
        raise SceneFormatError(f"scene file: unknown version {_shown(version)} (this backend reads versions "
                               f"{OLDEST_VERSION} to {FORMAT_VERSION})",
                               "re-export the scene with a matching add-on, or update the backend")
    return _parse_object(Scene, data, "")


def to_dict(obj: Any) -> dict:
    """A Scene (or one of its parts) as the JSON value the file holds, without validation."""
    allowed, _ = _keys(type(obj), {"type": getattr(obj, "type", None)})
    return {f.name: f.metadata["kind"].dump(getattr(obj, f.name))
            for f in dataclasses.fields(obj) if f.name in allowed}


def validated(scene: Scene) -> Scene:
    """The scene as a reader would see it, or SceneFormatError naming the bad field."""
    return parse_scene(to_dict(scene))


def dumps(scene: Scene) -> str:
    """The scene file's text; SceneFormatError if the scene breaks the format."""
    return json.dumps(to_dict(validated(scene)), indent=2, allow_nan=False)


def _reject_duplicates(pairs: list[tuple[str, Any]]) -> dict:
    data = {}
    for key, value in pairs:
        if key in data:
            raise SceneFormatError(f"scene file: the field '{key}' appears twice in one object",
                                   "keep one of them")
        data[key] = value
    return data


def read_text(path: Path) -> str:
    """The scene file's text: refuses directories, FIFOs (without blocking on them),
    devices, link loops, oversized files and invalid UTF-8 with the reason."""
    path = Path(path)
    name = f"scene file '{path}'"
    try:
        info = os.stat(path)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise SceneFormatError(f"{name} is a loop of symbolic links", "point the link at the scene file") from exc
        if exc.errno == errno.ENOENT and path.is_symlink():
            raise SceneFormatError(f"{name} is a symbolic link to '{os.readlink(path)}', which does not exist",
                                   "fix the link or give the file's own path") from exc
        if exc.errno == errno.ENOENT:
            raise SceneFormatError(f"{name} does not exist", "check the path") from exc
        raise SceneFormatError(f"cannot read {name}: {exc.strerror}", "check the path and its permissions") from exc
    _require_regular(info.st_mode, name)
    if info.st_size > MAX_FILE_BYTES:
        raise SceneFormatError(f"{name} is {info.st_size} bytes, larger than any scene file "
                               f"({MAX_FILE_BYTES >> 20} MiB at most)", "give the path of a scene .json file")
    try:
        # O_NONBLOCK: should the path become a FIFO after the check, opening it still returns at once.
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as f:
            _require_regular(os.fstat(f.fileno()).st_mode, name)
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise SceneFormatError(f"cannot read {name}: {exc.strerror}", "check the path and its permissions") from exc
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SceneFormatError(f"{name} is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})",
                               "save the scene file as UTF-8 JSON") from exc


def _require_regular(mode: int, name: str) -> None:
    if stat.S_ISDIR(mode):
        raise SceneFormatError(f"{name} is a directory", "give the path of the scene's .json file inside it")
    if stat.S_ISFIFO(mode):
        raise SceneFormatError(f"{name} is a named pipe (FIFO), not a file", "write the scene to a regular file")
    if not stat.S_ISREG(mode):
        raise SceneFormatError(f"{name} is not a regular file (a device or a socket)", "give a scene .json file")


def loads(text: str, name: str = "scene file") -> Any:
    """Decode JSON text; every decoding failure becomes a SceneFormatError."""
    try:
        return json.loads(text, object_pairs_hook=_reject_duplicates)
    except json.JSONDecodeError as exc:
        raise SceneFormatError(f"{name} is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}",
                               "fix the JSON syntax") from exc
    except RecursionError as exc:
        raise SceneFormatError(f"{name} nests lists or objects too deeply for a JSON reader",
                               "a scene file nests at most 5 levels; fix or re-export it") from exc
    except ValueError as exc:  # e.g. an integer beyond Python's digit limit
        raise SceneFormatError(f"{name} holds a value JSON cannot read: {exc}", "fix the value") from exc


def read_scene(path: Path) -> Scene:
    """Read, decode and validate a scene file."""
    return parse_scene(loads(read_text(path), f"scene file '{path}'"))


def field_table() -> list[tuple[str, str, str, str]]:
    """(section, field, default, range) of every field, as docs/scene-format.md states them."""
    rows = []
    for cls in CLASSES:
        for f in dataclasses.fields(cls):
            kind = f.metadata["kind"]
            if f.metadata["default_text"] is not None:
                default = f.metadata["default_text"]
            elif f.default is dataclasses.MISSING:
                default = "required"
            else:
                default = json.dumps(kind.dump(f.default))
            rows.append((cls.SECTION, f.name, default, f.metadata["range_text"] or kind.range_text()))
    return rows
