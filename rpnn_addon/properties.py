"""Per-scene settings and the last comparison's metrics."""

import bpy

from .export.world import DEFAULT_BAKE_WIDTH, MAX_BAKE_WIDTH, MIN_BAKE_WIDTH
from .scene_schema import DEFAULT_MAX_BOUNCES

METHODS = [("AUTO", "Auto", "The backend picks the RPNN or the path tracer, whichever reaches the quality sooner"),
           ("RPNN", "RPNN", "Radiance-predicting neural network (fast)"),
           ("PATH_TRACE", "Path Trace", "The backend's reference volume path tracer")]


def even_bake_width(_settings, value: int, _stored: int, _is_set: bool) -> int:
    """The map is width x width / 2: an odd width rounds up to the next even one, within the bounds."""
    return min(max(value + value % 2, MIN_BAKE_WIDTH), MAX_BAKE_WIDTH)


class RPNNSceneSettings(bpy.types.PropertyGroup):
    method: bpy.props.EnumProperty(name="Method", items=METHODS, default="AUTO")
    samples: bpy.props.IntProperty(name="Samples", default=16, min=1, soft_max=4096,
                                   description="Samples per pixel")
    max_bounces: bpy.props.IntProperty(name="Max Bounces", default=DEFAULT_MAX_BOUNCES, min=0, soft_max=4096,
                                       description="Scattering events per path (Cycles: Volume Bounces)")
    explicit_bounces_auto: bpy.props.BoolProperty(
        name="Auto", default=True,
        description="RPNN: choose the explicit bounces from the model and the samples (the general model: 1; "
                    "the albedo-0.99 models: 1 from 128 samples on, else 0)")
    explicit_bounces: bpy.props.IntProperty(
        name="Explicit Bounces", default=0, min=0, soft_max=2,
        description="RPNN: scatterings path-traced before the network takes over. 0: smoothest at low sample "
                    "counts; 1: closer to the path-traced result at 128 samples and more (less of the network's "
                    "bias), noisier below")
    sky_bake_width: bpy.props.IntProperty(
        name="Sky Bake Width", default=DEFAULT_BAKE_WIDTH, min=MIN_BAKE_WIDTH, max=MAX_BAKE_WIDTH,
        subtype="PIXEL", set_transform=even_bake_width,
        description="Width in pixels of the map a World that is not a constant colour is baked into (height: "
                    "half of it; even widths only). Wider keeps a Sky Texture's sun disc and an HDRI's detail "
                    "sharper and costs more bake time and backend memory. Cached per world and width")
    seed: bpy.props.IntProperty(name="Seed", default=0, min=0)
    use_animated_seed: bpy.props.BoolProperty(
        name="Animated Seed", default=False,
        description="Add the frame number to the seed: independent noise per frame (as Cycles' Animated Seed)")
    denoise: bpy.props.BoolProperty(
        name="Denoise", default=False,
        description="Denoise the backend's render with Open Image Denoise (albedo guide), as Cycles' denoiser "
                    "does; fewer samples for a smooth image, at the cost of some fine detail")
    model: bpy.props.StringProperty(name="Model", subtype="FILE_PATH",
                                    description="RPNN model file (empty: the shipped model)")
    output_dir: bpy.props.StringProperty(name="Output", subtype="DIR_PATH",
                                         description="Folder for renders (empty: Blender's temporary folder)")
    reference_samples: bpy.props.IntProperty(name="Reference Samples", default=256, min=1)
    last_render: bpy.props.StringProperty(subtype="FILE_PATH", options={"SKIP_SAVE"})
    last_reference: bpy.props.StringProperty(subtype="FILE_PATH", options={"SKIP_SAVE"})
    metrics_valid: bpy.props.BoolProperty(default=False, options={"SKIP_SAVE"})
    relmse: bpy.props.FloatProperty(name="relMSE", precision=5, options={"SKIP_SAVE"})
    flip: bpy.props.FloatProperty(name="FLIP", precision=4, options={"SKIP_SAVE"})
    mean_ratio: bpy.props.FloatProperty(name="Mean Ratio", precision=4, options={"SKIP_SAVE"})
    previous_compositor: bpy.props.PointerProperty(type=bpy.types.NodeTree)


CLASSES = (RPNNSceneSettings,)


def register() -> None:
    bpy.types.Scene.rpnn = bpy.props.PointerProperty(type=RPNNSceneSettings)


def unregister() -> None:
    del bpy.types.Scene.rpnn
