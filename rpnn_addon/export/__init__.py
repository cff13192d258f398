"""Blender scene -> RPNN scene file (docs/scene-format.md).

Reads the evaluated scene into the format's dataclasses (rpnn_addon/scene_schema.py,
the backend's own definition of the format) and writes them through it; it never
imports the backend. What the scene file cannot express is collected as warnings,
never silently dropped: the operator reports them.
"""

from .errors import ExportError
from .scene import ExportResult, export_scene

__all__ = ["ExportError", "ExportResult", "export_scene"]
