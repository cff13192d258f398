"""Sun lamps (any number) and the World as a uniform sky; other lights are reported."""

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


def export_world(world: bpy.types.World | None, warnings: list[str]) -> schema.Sky:
    """Uniform sky radiance = Background colour x strength."""
    if world is None:
        return schema.Sky()
    if not world.use_nodes or world.node_tree is None:
        return schema.Sky(radiance=tuple(float(c) for c in world.color))
    tree = world.node_tree
    output = next((n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputWorld" and n.is_active_output), None)
    if output is None or not output.inputs["Surface"].is_linked:
        return schema.Sky()
    node = output.inputs["Surface"].links[0].from_node
    if node.bl_idname != "ShaderNodeBackground":
        warnings.append(f"world '{world.name}': '{node.name}' is not a Background node; the sky is exported black")
        return schema.Sky()
    color = node.inputs["Color"]
    strength = node.inputs["Strength"]
    if color.is_linked or strength.is_linked:
        warnings.append(f"world '{world.name}': a textured or linked background is not supported; "
                        "using the unlinked colour x strength as a uniform sky")
    return schema.Sky(radiance=tuple(float(c) * float(strength.default_value) for c in color.default_value[:3]))
