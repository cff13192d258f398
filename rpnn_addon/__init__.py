"""RPNN Clouds: render Blender volumes with the external RPNN backend.

Blender-specific code only; the backend is a separate program reached through the
scene file (docs/scene-format.md) and a subprocess, never imported. The render engine
class is here, its work in engine.py (as the Cycles add-on does it).
"""

import bpy

from . import engine, operators, preferences, properties, ui


class RPNNRenderEngine(bpy.types.RenderEngine):
    bl_idname = ui.ENGINE
    bl_label = "RPNN Clouds"
    bl_use_shading_nodes_custom = False  # Cycles' shader nodes: Principled Volume, Volume Scatter, ...
    bl_use_eevee_viewport = True  # Material Preview shading draws with EEVEE

    def render(self, depsgraph):
        engine.render(self, depsgraph)

    def update_render_passes(self, scene=None, renderlayer=None):
        engine.update_render_passes(self, scene, renderlayer)


_CLASSES = (*properties.CLASSES, *preferences.CLASSES, *operators.CLASSES, *ui.CLASSES, RPNNRenderEngine)


@bpy.app.handlers.persistent
def _render_job_ended(scene=None, *_args) -> None:
    # The world bake's nested Cycles render ends too; it must not close the RPNN job's backend.
    if getattr(getattr(scene, "render", None), "engine", ui.ENGINE) == ui.ENGINE:
        engine.close_server()


_JOB_END_HANDLERS = (bpy.app.handlers.render_complete, bpy.app.handlers.render_cancel)


def register() -> None:
    for cls in _CLASSES:
        bpy.utils.register_class(cls)
    properties.register()
    ui.register()
    for handlers in _JOB_END_HANDLERS:
        handlers.append(_render_job_ended)


def unregister() -> None:
    for handlers in _JOB_END_HANDLERS:
        if _render_job_ended in handlers:
            handlers.remove(_render_job_ended)
    engine.close_server()
    ui.unregister()
    properties.unregister()
    for cls in reversed(_CLASSES):
        bpy.utils.unregister_class(cls)
