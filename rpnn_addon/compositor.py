"""Show a rendered EXR: an Image datablock, a dedicated compositor node group, the
Image Editor. The user's own compositor group is remembered so it can be restored."""

from __future__ import annotations

import os
from pathlib import Path

import bpy

GROUP_NAME = "RPNN Result"


def load_image(path: Path, name: str) -> bpy.types.Image:
    image = bpy.data.images.get(name)
    if image is not None and os.path.normpath(bpy.path.abspath(image.filepath)) == os.path.normpath(str(path)):
        image.reload()
    else:
        if image is not None:
            bpy.data.images.remove(image)
        image = bpy.data.images.load(str(path), check_existing=False)
        image.name = name
    image.colorspace_settings.name = "Linear Rec.709"
    return image


def _result_group(image: bpy.types.Image) -> bpy.types.NodeTree:
    group = bpy.data.node_groups.get(GROUP_NAME)
    if group is None or group.bl_idname != "CompositorNodeTree":
        group = bpy.data.node_groups.new(GROUP_NAME, "CompositorNodeTree")
    group.nodes.clear()
    if not any(item.item_type == "SOCKET" and item.in_out == "OUTPUT" for item in group.interface.items_tree):
        group.interface.new_socket(name="Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    image_node = group.nodes.new("CompositorNodeImage")
    image_node.image = image
    # The compositor's output has the render resolution: an image of another size (the
    # resolution changed since it was rendered) is fitted into it, the scene left as it is.
    fit = group.nodes.new("CompositorNodeScale")
    fit.inputs["Type"].default_value = "Render Size"
    fit.inputs["Frame Type"].default_value = "Fit"
    fit.location = (200, 0)
    output = group.nodes.new("NodeGroupOutput")
    output.location = (400, 0)
    group.links.new(image_node.outputs["Image"], fit.inputs["Image"])
    group.links.new(fit.outputs["Image"], output.inputs[0])
    return group


def show_in_compositor(scene: bpy.types.Scene, image: bpy.types.Image) -> list[str]:
    """Route the image through the RPNN Result group; returns notes for the user."""
    notes = []
    group = _result_group(image)
    current = scene.compositing_node_group
    if current is not None and current != group:
        scene.rpnn.previous_compositor = current
        notes.append(f"compositor switched to '{GROUP_NAME}'; 'Restore Compositor' brings back '{current.name}'")
    scene.compositing_node_group = group
    render = scene.render
    size = tuple(image.size)
    render_size = (int(render.resolution_x * render.resolution_percentage / 100),
                   int(render.resolution_y * render.resolution_percentage / 100))
    if render_size != size:
        notes.append(f"the image is {size[0]}x{size[1]}, the render resolution {render_size[0]}x{render_size[1]}: "
                     "the compositor fits the image in; render again for full detail")
    return notes


def show_in_image_editors(image: bpy.types.Image) -> None:
    window_manager = bpy.context.window_manager
    for window in window_manager.windows if window_manager else []:
        for area in window.screen.areas:
            if area.type == "IMAGE_EDITOR":
                area.spaces.active.image = image


def restore_compositor(scene: bpy.types.Scene) -> bool:
    previous = scene.rpnn.previous_compositor
    if previous is None:
        return False
    scene.compositing_node_group = previous
    scene.rpnn.previous_compositor = None
    return True
