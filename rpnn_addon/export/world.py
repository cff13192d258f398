"""The World as the scene file's sky: a constant Background as a uniform radiance, any
other world (Sky Texture of every type, Environment Texture, any node tree) baked by
Cycles into an equirectangular EXR map beside the scene file, cached per world.

The bake renders the world itself: a temporary scene with only the world and an
equirectangular panoramic camera at the origin, looking along +X with +Z up, so the
image is the map in Cycles' Environment Texture convention (docs/scene-format.md,
`sky`). A Sky Texture's sun disc stays in the map and is importance-sampled from it
like any bright pixel (docs/sky.md).
"""

from __future__ import annotations

import hashlib
import math
import os
from pathlib import Path

import bpy

from .. import scene_schema as schema

DEFAULT_BAKE_WIDTH = 1024  # map width in pixels; the height is half of it
# The add-on setting's bounds: 64 pixels wide is 5.6 degrees a pixel; 8192 wide (33 Mpixels)
# takes about 1.8 GiB in the backend (rpnn.environment.environment_bytes).
MIN_BAKE_WIDTH, MAX_BAKE_WIDTH = 64, 8192
BAKE_SAMPLES = 64  # Cycles samples per map pixel: the box filter averages a sun disc over its pixel
# Bump when the bake's set-up changes, so that cached maps are made again.
BAKE_VERSION = 1


def export_world(world: bpy.types.World | None, folder: Path, warnings: list[str],
                 bake_width: int = DEFAULT_BAKE_WIDTH) -> schema.Sky:
    """The sky of `world` (original or evaluated): black without one, a uniform radiance
    for a constant Background (colour x strength), else a map baked into `folder`
    (`bake_width` x `bake_width` / 2 pixels), reused while the world and the settings
    are unchanged."""
    if world is None:
        return schema.Sky()
    if not world.use_nodes or world.node_tree is None:
        return schema.Sky(radiance=tuple(float(c) for c in world.color))
    tree = world.node_tree
    output = next((n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputWorld" and n.is_active_output), None)
    if output is None:
        return schema.Sky()
    if output.inputs["Volume"].is_linked:
        warnings.append(f"world '{world.name}': the world volume (fog) is not supported by RPNN and is ignored")
    if not output.inputs["Surface"].is_linked:
        return schema.Sky()
    node = output.inputs["Surface"].links[0].from_node
    if node.bl_idname == "ShaderNodeBackground" and not any(s.is_linked for s in node.inputs):
        strength = float(node.inputs["Strength"].default_value)
        return schema.Sky(radiance=tuple(float(c) * strength for c in node.inputs["Color"].default_value[:3]))
    if any(n.bl_idname == "ShaderNodeLightPath" for n in _all_nodes(tree)):
        warnings.append(f"world '{world.name}': its Light Path node gives other rays other colours; the sky is "
                        "baked as camera rays see it")
    if bake_width < 2 or bake_width % 2:
        raise ValueError(f"the sky bake width must be an even number of pixels >= 2, not {bake_width}")
    name = f"sky-{world_hash(world, bake_width)}.exr"
    path = Path(folder) / name
    if not path.is_file():
        bake_world(world.original, path, bake_width)
    return schema.Sky(map=name)


def _all_nodes(tree: bpy.types.NodeTree, seen: set | None = None):
    """Every node of `tree` and of the node groups inside it."""
    seen = set() if seen is None else seen
    for node in tree.nodes:
        yield node
        group = getattr(node, "node_tree", None)
        if group is not None and group.name not in seen:
            seen.add(group.name)
            yield from _all_nodes(group, seen)


# Nested settings deeper than this are named, not read: a struct pointing back at its
# owner would otherwise recurse without end (node settings nest two or three deep).
MAX_STRUCT_DEPTH = 6


def _value_text(value, depth: int = 0) -> str:
    if isinstance(value, bpy.types.Image):
        return f"image:{value.filepath}:{tuple(value.size)}:{value.source}:{value.colorspace_settings.name}" + (
            f":{os.stat(bpy.path.abspath(value.filepath)).st_mtime_ns}" if value.filepath and os.path.isfile(
                bpy.path.abspath(value.filepath)) else "")
    if isinstance(value, bpy.types.ID):
        return f"id:{value.name}"
    if isinstance(value, bpy.types.bpy_struct):  # a colour ramp, curves, image user, texture mapping
        return _struct_text(value, depth + 1) if depth < MAX_STRUCT_DEPTH else f"struct:{type(value).__name__}"
    if hasattr(value, "__len__") and not isinstance(value, str):
        try:
            return repr(tuple(value))
        except TypeError:
            return repr(value)
    return repr(value)


def _struct_text(struct: bpy.types.bpy_struct, depth: int) -> str:
    """Nested settings (colour ramp stops, curve points, image user) by value: their repr
    is a path, or for an evaluated world a memory address, and holds none of the values."""
    parts = []
    for prop in struct.bl_rna.properties:
        if prop.identifier in ("rna_type", "select"):
            continue
        if prop.type == "COLLECTION":
            items = ",".join(_value_text(item, depth) for item in getattr(struct, prop.identifier))
            parts.append(f"{prop.identifier}=[{items}]")
        elif prop.type == "POINTER" or not prop.is_readonly:
            parts.append(f"{prop.identifier}={_value_text(getattr(struct, prop.identifier), depth)}")
    return "{" + ";".join(parts) + "}"


def _tree_text(tree: bpy.types.NodeTree, lines: list[str], seen: set) -> None:
    for node in sorted(tree.nodes, key=lambda n: n.name):
        lines.append(f"node {node.name} {node.bl_idname} mute={node.mute}")
        for prop in node.bl_rna.properties:
            if prop.is_readonly and prop.type != "POINTER" or prop.identifier in _SKIPPED_PROPERTIES:
                continue
            lines.append(f"  {prop.identifier}={_value_text(getattr(node, prop.identifier, None))}")
        for socket in node.inputs:
            if hasattr(socket, "default_value") and not socket.is_linked:
                lines.append(f"  in {socket.identifier}={_value_text(socket.default_value)}")
        group = getattr(node, "node_tree", None)
        if group is not None and group.name not in seen:
            seen.add(group.name)
            lines.append(f"group {group.name}")
            _tree_text(group, lines, seen)
    for link in tree.links:
        lines.append(f"link {link.from_node.name}.{link.from_socket.identifier} -> "
                     f"{link.to_node.name}.{link.to_socket.identifier} muted={link.is_muted}")


# Node properties that do not change what the world renders.
_SKIPPED_PROPERTIES = {"location", "location_absolute", "width", "height", "dimensions", "select", "show_options",
                       "show_preview", "hide", "show_texture", "color", "use_custom_color", "label", "parent",
                       "color_tag", "warning_propagation", "rna_type", "inputs", "outputs", "internal_links",
                       "type"}


def world_hash(world: bpy.types.World, bake_width: int) -> str:
    """A short hash of everything the baked map depends on: the node tree (node groups
    and images included), the bake's settings and Blender's version."""
    lines = [f"bake {BAKE_VERSION} {bake_width} {BAKE_SAMPLES} {bpy.app.version_string}"]
    _tree_text(world.node_tree, lines, set())
    return hashlib.sha256("\n".join(lines).encode()).hexdigest()[:16]


def bake_world(world: bpy.types.World, path: Path, width: int) -> None:
    """Render the original `world` alone with Cycles into the equirectangular EXR `path`
    (written under a temporary name, then renamed). An evaluated world renders black.
    The render evaluates the world's animation at the context scene's current frame,
    which during an animation render is the frame being rendered."""
    scene = bpy.data.scenes.new("rpnn-sky-bake")
    camera_data = bpy.data.cameras.new("rpnn-sky-bake")
    camera = bpy.data.objects.new("rpnn-sky-bake", camera_data)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.exr")
    try:
        camera_data.type = "PANO"
        camera_data.panorama_type = "EQUIRECTANGULAR"
        camera_data.longitude_min, camera_data.longitude_max = -math.pi, math.pi
        camera_data.latitude_min, camera_data.latitude_max = -math.pi / 2, math.pi / 2
        # Blender cameras look along local -Z with +Y up: rotated to look along +X with +Z up.
        camera.rotation_euler = (math.pi / 2, 0.0, -math.pi / 2)
        scene.collection.objects.link(camera)
        scene.camera = camera
        scene.world = world
        scene.render.engine = "CYCLES"
        scene.render.resolution_x, scene.render.resolution_y = width, width // 2
        scene.render.resolution_percentage = 100
        scene.render.film_transparent = False
        scene.render.use_compositing = False
        scene.render.use_sequencer = False
        scene.view_settings.view_transform = "Standard"
        scene.view_settings.look = "None"
        scene.view_settings.exposure = 0.0
        scene.view_settings.gamma = 1.0
        cycles = scene.cycles
        cycles.device = "CPU"
        cycles.samples = BAKE_SAMPLES
        cycles.use_adaptive_sampling = False
        cycles.use_denoising = False
        cycles.sample_clamp_direct = 0.0
        cycles.sample_clamp_indirect = 0.0
        cycles.pixel_filter_type = "BOX"
        cycles.filter_width = 1.0
        settings = scene.render.image_settings
        settings.file_format = "OPEN_EXR"
        settings.color_depth = "32"
        settings.color_mode = "RGB"
        scene.render.filepath = str(tmp)
        bpy.ops.render.render(write_still=True, scene=scene.name)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
        bpy.data.objects.remove(camera)
        bpy.data.cameras.remove(camera_data)
        bpy.data.scenes.remove(scene)
