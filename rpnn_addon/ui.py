"""Panels: Render Properties and the 3D viewport sidebar show the same controls."""

import bpy


def draw_rpnn_panel(layout: bpy.types.UILayout, context: bpy.types.Context) -> None:
    settings = context.scene.rpnn
    layout.use_property_split = True
    layout.use_property_decorate = False
    layout.prop(settings, "method")
    layout.prop(settings, "samples")
    layout.prop(settings, "max_bounces")
    layout.prop(settings, "denoise")
    if settings.method == "RPNN":
        row = layout.row(align=True)
        count = row.row(align=True)
        count.enabled = not settings.explicit_bounces_auto
        count.prop(settings, "explicit_bounces")
        row.prop(settings, "explicit_bounces_auto", toggle=True)
        layout.prop(settings, "model")
    layout.prop(settings, "output_dir")
    col = layout.column(align=True)
    render = col.operator("rpnn.render", text="Render RPNN" if settings.method == "RPNN" else "Render Path Traced",
                          icon="RENDER_STILL")
    render.method = settings.method
    col.separator()
    row = col.row(align=True)
    row.prop(settings, "reference_samples", text="Reference")
    col.operator("rpnn.render_cycles_reference", icon="SHADING_RENDERED")
    col.operator("rpnn.compare", icon="IMAGE_REFERENCE")
    if settings.metrics_valid:
        box = layout.box()
        box.label(text=f"relMSE {settings.relmse:.4g}   FLIP {settings.flip:.4f}   mean ratio {settings.mean_ratio:.4f}")
    if settings.previous_compositor is not None:
        layout.operator("rpnn.restore_compositor", icon="LOOP_BACK")


class _RPNNPanel:
    bl_label = "RPNN Clouds"

    def draw(self, context):
        draw_rpnn_panel(self.layout, context)


class RPNN_PT_render(_RPNNPanel, bpy.types.Panel):
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"


class RPNN_PT_viewport(_RPNNPanel, bpy.types.Panel):
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "RPNN"


CLASSES = (RPNN_PT_render, RPNN_PT_viewport)
