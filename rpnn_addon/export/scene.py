"""Assemble the scene file from volumes, lights, world and camera."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import bpy

from .. import scene_schema as schema
from .camera import export_camera
from .errors import ExportError
from .lights import export_suns_and_unsupported_lights
from .world import DEFAULT_BAKE_WIDTH, export_world
from .volumes import export_volume

# Object types that are not rendered by RPNN but harmless to ignore silently.
_SILENT_TYPES = {"CAMERA", "LIGHT", "EMPTY", "ARMATURE", "LATTICE", "LIGHT_PROBE", "SPEAKER"}


@dataclass
class ExportResult:
    scene_path: Path
    data: dict  # the file's content as JSON values
    warnings: list[str] = field(default_factory=list)


def _rendered(obj: bpy.types.Object, view_layer: bpy.types.ViewLayer) -> bool:
    return not obj.hide_render and obj.visible_get(view_layer=view_layer)


def export_scene(context: bpy.types.Context, folder: Path, method: str, samples: int, seed: int,
                 max_bounces: int, sky_bake_width: int = DEFAULT_BAKE_WIDTH) -> ExportResult:
    """Write `scene.json` (and any VDBs evaluated volumes need, and the world baked into a
    `sky_bake_width` wide map unless it is a constant colour) into `folder`."""
    scene = context.scene
    view_layer = context.view_layer
    depsgraph = context.evaluated_depsgraph_get()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    warnings: list[str] = []
    if scene.camera is None:
        raise ExportError("the scene has no camera: add one and set it as the scene camera")
    volumes = []
    unsupported_geometry = []
    for obj in scene.objects:
        if not _rendered(obj, view_layer):
            continue
        if obj.type == "VOLUME":
            volumes.append(export_volume(obj, depsgraph, folder, len(volumes), warnings))
        elif obj.type not in _SILENT_TYPES:
            unsupported_geometry.append(obj.name)
    if unsupported_geometry:
        warnings.append("not rendered by RPNN (only volumes are): " + ", ".join(sorted(unsupported_geometry)))
    if not volumes:
        raise ExportError("the scene has no visible volume object: add a Volume (e.g. import a VDB) to render")
    suns = export_suns_and_unsupported_lights(scene, view_layer, warnings)
    sky = export_world(scene.world, folder, warnings, sky_bake_width)
    if not suns and max(sky.radiance) <= 0.0 and not sky.map:
        warnings.append("no sun and a black world: the image will be black")
    exported = schema.Scene(volumes=volumes, suns=suns, sky=sky, camera=export_camera(scene, warnings),
                            render=schema.Render(method=method, samples=samples, seed=seed, max_bounces=max_bounces))
    try:
        text = schema.dumps(exported)
    except schema.SceneFormatError as exc:
        problem = exc.problem.removeprefix("scene file: ")
        raise ExportError(f"the scene cannot be written as an RPNN scene file: {problem} ({exc.fix})") from exc
    path = folder / "scene.json"
    tmp = folder / f".scene.json.{os.getpid()}.tmp"
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    return ExportResult(path, json.loads(text), warnings)
