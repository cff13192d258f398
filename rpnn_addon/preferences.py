"""Add-on preferences: where the backend is, and a button that checks it."""

import bpy

from .backend import BackendError, backend_command, backend_version


def addon_preferences(context: bpy.types.Context) -> "RPNNPreferences | None":
    addon = context.preferences.addons.get(__package__.rpartition(".")[0] or __package__)
    return addon.preferences if addon is not None else None


def configured_backend(context: bpy.types.Context) -> list[str]:
    prefs = addon_preferences(context)
    return backend_command(prefs.backend if prefs is not None else "rpnn")


class RPNNPreferences(bpy.types.AddonPreferences):
    bl_idname = __package__.rpartition(".")[0] or __package__

    backend: bpy.props.StringProperty(
        name="Backend", default="rpnn", subtype="FILE_PATH",
        description="The backend's `rpnn` command (the RPNN_BACKEND environment variable overrides it)")

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "backend")
        layout.operator("rpnn.check_backend", icon="CHECKMARK")


class RPNN_OT_check_backend(bpy.types.Operator):
    """Run the backend and report its version, or what is wrong"""

    bl_idname = "rpnn.check_backend"
    bl_label = "Check Backend"

    def execute(self, context):
        try:
            version = backend_version(configured_backend(context))
        except BackendError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"RPNN backend: {version}")
        return {"FINISHED"}


CLASSES = (RPNNPreferences, RPNN_OT_check_backend)
