"""Panels: Render Properties and the 3D viewport sidebar show the same controls; with
the RPNN engine, Blender's material, world and light panels that Cycles has as well."""

import bpy

ENGINE = "RPNN"
# Property contexts whose Cycles panels edit what RPNN renders (materials, world, lights, volumes).
SHARED_CONTEXTS = {"material", "world", "data"}


def draw_rpnn_panel(layout: bpy.types.UILayout, context: bpy.types.Context) -> None:
    settings = context.scene.rpnn
    layout.use_property_split = True
    layout.use_property_decorate = False
    layout.prop(settings, "method")
    layout.prop(settings, "samples")
    layout.prop(settings, "max_bounces")
    layout.prop(settings, "sky_bake_width")
    layout.prop(settings, "denoise")
    layout.prop(settings, "use_animated_seed")
    if settings.method != "PATH_TRACE":
        row = layout.row(align=True)
        count = row.row(align=True)
        count.enabled = not settings.explicit_bounces_auto
        count.prop(settings, "explicit_bounces")
        row.prop(settings, "explicit_bounces_auto", toggle=True)
        layout.prop(settings, "model")
    layout.prop(settings, "output_dir")
    col = layout.column(align=True)
    if context.engine == ENGINE:
        col.label(text="F12 renders the frame, Ctrl+F12 the animation", icon="INFO")
    else:
        render = col.operator("rpnn.render", text="Render Path Traced" if settings.method == "PATH_TRACE" else
                              "Render RPNN", icon="RENDER_STILL")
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


def _subclasses(cls: type):
    for sub in cls.__subclasses__():
        yield sub
        yield from _subclasses(sub)


def _cycles_panels() -> list[type]:
    return [panel for panel in set(_subclasses(bpy.types.Panel))
            if "CYCLES" in getattr(panel, "COMPAT_ENGINES", ()) and getattr(panel, "bl_context", "") in SHARED_CONTEXTS]


_ADDED_TO: list[tuple[type, object]] = []  # (panel, its own COMPAT_ENGINES before, or None when inherited)


def register() -> None:
    """Show the shared Cycles panels for RPNN. A panel that inherits COMPAT_ENGINES gets
    its own copy: Cycles' panels share one set, which also enables its render panels."""
    for panel in _cycles_panels():
        _ADDED_TO.append((panel, panel.__dict__.get("COMPAT_ENGINES")))
        panel.COMPAT_ENGINES = set(panel.COMPAT_ENGINES) | {ENGINE}


def unregister() -> None:
    for panel, own in reversed(_ADDED_TO):
        if own is None:
            del panel.COMPAT_ENGINES
        else:
            panel.COMPAT_ENGINES = own
    _ADDED_TO.clear()
