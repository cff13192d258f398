"""The scene camera with Blender's framing fields (the backend reproduces the view plane)."""

from __future__ import annotations

import bpy

from .. import scene_schema as schema
from .errors import ExportError


def export_camera(scene: bpy.types.Scene, warnings: list[str]) -> schema.Camera:
    obj = scene.camera
    cam = obj.data
    if cam.type == "PANO":
        raise ExportError(f"camera '{obj.name}' is panoramic: RPNN supports perspective and orthographic cameras")
    render = scene.render
    scale = render.resolution_percentage / 100.0
    width = int(render.resolution_x * scale)
    height = int(render.resolution_y * scale)
    if width < 1 or height < 1:
        raise ExportError(f"the render resolution is {width}x{height}: set a resolution of at least 1x1")
    if cam.dof.use_dof:
        warnings.append(f"camera '{obj.name}': depth of field is not supported (rendered in focus)")
    # The camera's world matrix without scale, as Cycles uses it.
    location, rotation, _ = obj.matrix_world.decompose()
    matrix = rotation.to_matrix().to_4x4()
    matrix.translation = location
    return schema.Camera(
        projection="orthographic" if cam.type == "ORTHO" else "perspective",
        camera_to_world=schema.matrix(matrix),
        focal_length_mm=float(cam.lens),
        sensor_width_mm=float(cam.sensor_width),
        sensor_height_mm=float(cam.sensor_height),
        sensor_fit=cam.sensor_fit.lower(),
        shift=(float(cam.shift_x), float(cam.shift_y)),
        ortho_scale=float(cam.ortho_scale),
        resolution=(width, height),
        pixel_aspect=(float(render.pixel_aspect_x), float(render.pixel_aspect_y)),
    )
