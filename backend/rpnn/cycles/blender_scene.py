"""Build a Blender scene from an RPNN scene file and render it with Cycles.

Runs inside Blender's Python only (the `bpy` wheel, or `blender --background
--python blender_scene.py -- ...`); never imported by the backend. Prints one JSON
line with the render time. The mapping is the inverse of the add-on's export and
uses only Cycles' own semantics:

- volume: Volume object (matrix_world = object_to_world) on the VDB file, render
  space as given, full float precision (Blender's default HALF quantises); a
  Principled Volume (Color = albedo, Density, Anisotropy = g) for HG, Volume
  Scatter (MIE, diameter) + Volume Absorption for Mie, with sigma_t = Density and
  sigma_s = albedo x Density in both;
- suns: SUN lamps, local -Z along the travel direction, energy x colour = irradiance;
- sky: constant World background, or the map as an Environment Texture
  (equirectangular, Closest interpolation: constant over a pixel as in our tracer)
  behind a Mapping node (Point, Rotation Z = sky.rotation), Strength = sky.strength;
- camera: the same framing fields; box pixel filter of width 1 so a pixel averages
  over its square like our tracer; no denoising, no adaptive sampling, no clamping.

`--denoise` and `--adaptive` (the benchmark's artist settings only) turn on Cycles'
OpenImageDenoise with albedo and normal passes, and adaptive sampling at Blender's
default noise threshold 0.01.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from pathlib import Path

import bpy
from mathutils import Matrix, Vector

if __package__:
    from ..scene import schema
else:
    # Run as a script by Blender's Python, which need not have the backend's dependencies:
    # load the (standard-library only) format module from its file.
    _spec = importlib.util.spec_from_file_location("rpnn_scene_schema",
                                                   Path(__file__).resolve().parents[1] / "scene" / "schema.py")
    schema = importlib.util.module_from_spec(_spec)
    sys.modules[_spec.name] = schema
    _spec.loader.exec_module(schema)


def _reset() -> bpy.types.Scene:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def _material(volume: schema.Volume, name: str) -> bpy.types.Material:
    material = bpy.data.materials.new(name)
    material.use_nodes = True
    tree = material.node_tree
    tree.nodes.clear()
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    albedo = [*volume.albedo, 1.0]
    phase = volume.phase
    if phase.type == "mie":
        # The grid must drive the density through an Attribute node: Cycles bounds a
        # volume by the active voxels of the grids its shader reads.
        attribute = tree.nodes.new("ShaderNodeAttribute")
        attribute.attribute_name = volume.grid
        scale = tree.nodes.new("ShaderNodeMath")
        scale.operation = "MULTIPLY"
        scale.inputs[1].default_value = volume.density
        tree.links.new(attribute.outputs["Fac"], scale.inputs[0])
        scatter = tree.nodes.new("ShaderNodeVolumeScatter")
        scatter.phase = "MIE"
        scatter.inputs["Diameter"].default_value = phase.diameter_um
        scatter.inputs["Color"].default_value = albedo
        absorb = tree.nodes.new("ShaderNodeVolumeAbsorption")
        absorb.inputs["Color"].default_value = albedo
        tree.links.new(scale.outputs[0], scatter.inputs["Density"])
        tree.links.new(scale.outputs[0], absorb.inputs["Density"])
        add = tree.nodes.new("ShaderNodeAddShader")
        tree.links.new(scatter.outputs[0], add.inputs[0])
        tree.links.new(absorb.outputs[0], add.inputs[1])
        tree.links.new(add.outputs[0], output.inputs["Volume"])
    else:
        principled = tree.nodes.new("ShaderNodeVolumePrincipled")
        principled.inputs["Color"].default_value = albedo
        principled.inputs["Density"].default_value = volume.density
        principled.inputs["Anisotropy"].default_value = phase.g
        principled.inputs["Absorption Color"].default_value = (0.0, 0.0, 0.0, 1.0)
        principled.inputs["Density Attribute"].default_value = volume.grid
        tree.links.new(principled.outputs[0], output.inputs["Volume"])
    return material


def _add_volume(scene: bpy.types.Scene, volume: schema.Volume, index: int) -> None:
    data = bpy.data.volumes.new(volume.name or f"volume{index}")
    data.filepath = volume.vdb
    data.render.space = volume.space.upper()
    data.render.precision = "FULL"
    data.render.clipping = 0.0
    obj = bpy.data.objects.new(data.name, data)
    obj.matrix_world = Matrix(volume.object_to_world)
    scene.collection.objects.link(obj)
    data.grids.load()
    grid = data.grids.get(volume.grid)
    if grid is None:
        raise SystemExit(f"{volume.vdb}: no grid '{volume.grid}'")
    expected = Matrix(volume.index_to_world)
    actual = obj.matrix_world @ grid.matrix_object
    if max(abs(a - b) for ra, rb in zip(actual, expected) for a, b in zip(ra, rb)) > 1e-5:
        raise SystemExit(f"volumes[{index}]: index_to_world is not object_to_world x the VDB's transform")
    data.materials.append(_material(volume, data.name))


def _add_sun(scene: bpy.types.Scene, sun: schema.Sun, index: int) -> None:
    strength = max(sun.irradiance)
    light = bpy.data.lights.new(f"sun{index}", "SUN")
    light.energy = strength
    light.color = [c / strength for c in sun.irradiance] if strength > 0 else (1.0, 1.0, 1.0)
    light.angle = sun.angle
    obj = bpy.data.objects.new(light.name, light)
    direction = Vector(sun.direction).normalized()
    obj.rotation_mode = "QUATERNION"
    obj.rotation_quaternion = direction.to_track_quat("-Z", "Y")
    scene.collection.objects.link(obj)


def _set_world(scene: bpy.types.Scene, sky: schema.Sky, base: Path) -> None:
    world = bpy.data.worlds.new("sky")
    world.use_nodes = True
    scene.world = world
    background = world.node_tree.nodes["Background"]
    if sky.map:
        path = base / sky.map  # an absolute map path replaces base
        tree = world.node_tree
        texture = tree.nodes.new("ShaderNodeTexEnvironment")
        texture.image = bpy.data.images.load(str(path), check_existing=True)
        texture.image.colorspace_settings.name = "Non-Color"
        texture.interpolation = "Closest"
        texture.projection = "EQUIRECTANGULAR"
        coordinates = tree.nodes.new("ShaderNodeTexCoord")
        mapping = tree.nodes.new("ShaderNodeMapping")
        mapping.vector_type = "POINT"
        mapping.inputs["Rotation"].default_value = (0.0, 0.0, sky.rotation)
        tree.links.new(coordinates.outputs["Generated"], mapping.inputs["Vector"])
        tree.links.new(mapping.outputs["Vector"], texture.inputs["Vector"])
        tree.links.new(texture.outputs["Color"], background.inputs["Color"])
        background.inputs["Strength"].default_value = sky.strength
        return
    radiance = sky.radiance
    strength = max(radiance)
    background.inputs["Color"].default_value = ([c / strength for c in radiance] + [1.0]
                                                if strength > 0 else (0.0, 0.0, 0.0, 1.0))
    background.inputs["Strength"].default_value = strength


def _add_camera(scene: bpy.types.Scene, cam: schema.Camera) -> None:
    data = bpy.data.cameras.new("camera")
    if cam.projection == "orthographic":
        data.type = "ORTHO"
        data.ortho_scale = cam.ortho_scale
    else:
        data.type = "PERSP"
        data.lens = cam.focal_length_mm
    data.sensor_width = cam.sensor_width_mm
    data.sensor_height = cam.sensor_height_mm
    data.sensor_fit = cam.sensor_fit.upper()
    data.shift_x, data.shift_y = cam.shift
    data.clip_start = 1e-4
    data.clip_end = 1e6
    obj = bpy.data.objects.new("camera", data)
    obj.matrix_world = Matrix(cam.camera_to_world)
    scene.collection.objects.link(obj)
    scene.camera = obj
    scene.render.resolution_x, scene.render.resolution_y = cam.resolution
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x, scene.render.pixel_aspect_y = cam.pixel_aspect


def build(scene_file: dict, samples: int, seed: int, max_bounces: int, threads: int,
          base: Path | None = None) -> bpy.types.Scene:
    """A Cycles scene from a decoded scene file (validated here; VDB paths as given, a
    relative sky map against `base`, the working directory without one)."""
    try:
        source = schema.parse_scene(scene_file)
    except schema.SceneFormatError as exc:
        raise SystemExit(str(exc)) from exc
    scene = _reset()
    for i, volume in enumerate(source.volumes):
        _add_volume(scene, volume, i)
    for i, sun in enumerate(source.suns):
        _add_sun(scene, sun, i)
    _set_world(scene, source.sky, base or Path.cwd())
    _add_camera(scene, source.camera)
    use_reference_settings(scene, samples, seed, max_bounces, threads)
    return scene


def use_reference_settings(scene: bpy.types.Scene, samples: int, seed: int, max_bounces: int, threads: int) -> None:
    """Cycles on the CPU as our tracer renders: no denoising, adaptive sampling or
    clamping, a box pixel filter of width 1, 32-bit RGBA EXR output."""
    scene.render.engine = "CYCLES"
    cycles = scene.cycles
    cycles.device = "CPU"
    cycles.samples = samples
    cycles.seed = seed
    cycles.use_animated_seed = False
    cycles.use_adaptive_sampling = False
    cycles.use_denoising = False
    cycles.sample_clamp_direct = 0.0
    cycles.sample_clamp_indirect = 0.0
    cycles.volume_bounces = max_bounces
    cycles.max_bounces = max_bounces
    cycles.transparent_max_bounces = 1024
    cycles.pixel_filter_type = "BOX"
    cycles.filter_width = 1.0
    scene.render.threads_mode = "FIXED"
    scene.render.threads = threads
    scene.render.film_transparent = False
    scene.view_settings.view_transform = "Standard"
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.render.image_settings.color_mode = "RGBA"


def use_artist_settings(scene: bpy.types.Scene, denoise: bool, adaptive: bool) -> None:
    """Cycles' OIDN denoiser with albedo + normal guides and/or adaptive sampling at
    Blender's defaults, as artists render (never for references)."""
    cycles = scene.cycles
    if denoise:
        cycles.use_denoising = True
        cycles.denoiser = "OPENIMAGEDENOISE"
        cycles.denoising_input_passes = "RGB_ALBEDO_NORMAL"
        cycles.denoising_prefilter = "ACCURATE"
        cycles.denoising_quality = "HIGH"
    if adaptive:
        cycles.use_adaptive_sampling = True
        cycles.adaptive_threshold = 0.01
        cycles.adaptive_min_samples = 0


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description="Render an RPNN scene file with Cycles.")
    parser.add_argument("scene")
    parser.add_argument("output")
    parser.add_argument("--samples", type=int, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-bounces", type=int, required=True)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--save-blend", help="also save the built scene as a .blend")
    parser.add_argument("--denoise", action="store_true", help="OIDN with albedo and normal passes")
    parser.add_argument("--adaptive", action="store_true", help="adaptive sampling, threshold 0.01")
    args = parser.parse_args(argv)
    try:
        scene_file = schema.loads(schema.read_text(Path(args.scene)))
    except schema.SceneFormatError as exc:
        raise SystemExit(str(exc)) from exc
    scene = build(scene_file, args.samples, args.seed, args.max_bounces, args.threads, Path(args.scene).parent)
    use_artist_settings(scene, args.denoise, args.adaptive)
    if args.save_blend:
        bpy.ops.wm.save_as_mainfile(filepath=args.save_blend)
    scene.render.filepath = args.output
    started = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    seconds = time.perf_counter() - started
    print("RPNN_CYCLES " + json.dumps({"seconds": seconds, "samples": args.samples}), flush=True)


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])
