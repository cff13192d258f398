"""Blender scene -> RPNN scene file (docs/scene-format.md).

Reads the evaluated scene and writes plain JSON; it never imports the backend.
What the scene file cannot express is collected as warnings, never silently
dropped: the operator reports them.
"""

from .scene import ExportError, ExportResult, export_scene

__all__ = ["ExportError", "ExportResult", "export_scene"]
