"""RPNN Clouds: render Blender volumes with the external RPNN backend.

Blender-specific code only; the backend is a separate program reached through the
scene file (docs/scene-format.md) and a subprocess, never imported.
"""

import bpy

from . import operators, preferences, properties, ui

_CLASSES = (*properties.CLASSES, *preferences.CLASSES, *operators.CLASSES, *ui.CLASSES)


def register() -> None:
    for cls in _CLASSES:
        bpy.utils.register_class(cls)
    properties.register()


def unregister() -> None:
    properties.unregister()
    for cls in reversed(_CLASSES):
        bpy.utils.unregister_class(cls)
