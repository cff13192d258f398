"""Sun lamps (any number); other lights are reported (the World is export.world's)."""

from __future__ import annotations

import bpy
from mathutils import Vector

from .. import scene_schema as schema


def export_suns_and_unsupported_lights(scene: bpy.types.Scene, view_layer: bpy.types.ViewLayer,
                                       warnings: list[str]) -> list[schema.Sun]:
    suns = []
    unsupported = []
    for obj in scene.objects:
        if obj.type != "LIGHT" or obj.hide_render or not obj.visible_get(view_layer=view_layer):
            continue
        light = obj.data
        if light.type != "SUN":
            unsupported.append(f"{obj.name} ({light.type.lower()})")
            continue
        if light.use_nodes:
            warnings.append(f"sun '{obj.name}': light nodes are ignored (strength x colour only)")
        direction = (obj.matrix_world.to_3x3() @ Vector((0.0, 0.0, -1.0)))
        if direction.length == 0.0:
            unsupported.append(f"{obj.name} (zero scale)")
            continue
        direction.normalize()
        irradiance = tuple(float(light.energy) * float(c) for c in light.color)
        suns.append(schema.Sun(direction=tuple(direction), irradiance=irradiance, angle=float(light.angle)))
    if unsupported:
        warnings.append("lights not supported by RPNN (only suns are), ignored: " + ", ".join(unsupported))
    return suns
