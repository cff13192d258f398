"""The RPNN on clouds made with Blender's own tools, against Cycles rendering the .blend.

    .venv/bin/python samples/measure_blender_clouds.py --out DIR [--samples 256]
        [--reference-samples 1024] [--noise-samples 64] [--threads 1]

Issue 22's first measurement, repeatable: each cloud is a Volume object with a Mesh to
Volume modifier (a heap of spheres for a cumulus, a flattened cube for a stratus) and a
Volume Displace modifier driven by a Clouds texture, the way Blender users model clouds;
no generator of ours is involved. Principled Volume, Color white (albedo 1.0),
Anisotropy 0.85; one 3 W/m² sun; a black world or a blue one (0.3, 0.4, 0.6); 128².
The reference is Cycles on the Blender scene itself (no denoiser, box filter, 1024
volume bounces, Cycles' maximum), so the add-on's export is under test too. The scene
is exported through the add-on and rendered by the RPNN at the renderer's defaults
(rpnn.bench.generalization.rpnn_row: mean ratio, relMSE and FLIP over the cloud's
pixels with the reference's noise removed, measured with a second Cycles image of
--noise-samples), and by our path tracer at --noise-samples for its mean against
Cycles. The cloud's pixels are those our path tracer gives alpha above 0.5 (Cycles'
alpha is 1 wherever the world is rendered). Prints a row per case and writes
OUT/blender_clouds.json; Cycles images are kept in OUT and reused.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import bpy
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from rpnn.atomic import atomic_path  # noqa: E402
from rpnn.bench.common import name_list  # noqa: E402
from rpnn.bench.generalization import print_row, reference_relmse_noise, rpnn_row  # noqa: E402
from rpnn.cycles.blender_scene import use_reference_settings  # noqa: E402
from rpnn.image_io import read_exr  # noqa: E402
from rpnn.neural.domain import cloud_size_mfp  # noqa: E402
from rpnn.process import set_threads  # noqa: E402
from rpnn.render import render_path_traced  # noqa: E402
from rpnn.scene.build import build_render_scene  # noqa: E402
from rpnn.scene.format import load_scene_file  # noqa: E402
from rpnn_addon.export.scene import export_scene  # noqa: E402

CYCLES_BOUNCES = 1024  # Cycles' maximum volume_bounces
WORLDS = {"black": (0.0, 0.0, 0.0), "blue": (0.3, 0.4, 0.6)}
CLOUDS = {
    # spheres (centre, radius) joined into one mesh; Principled Volume density
    "cumulus": dict(spheres=[((0, 0, 0), 0.8), ((0.7, 0.2, -0.1), 0.6), ((-0.6, -0.1, -0.15), 0.55),
                             ((0.1, 0.1, 0.55), 0.5)], density=40.0, displace=0.35, texture_size=0.45,
                    camera=((0.0, -4.6, 0.5), 85.0)),
    "stratus": dict(box=(2.2, 1.6, 0.3), density=120.0, displace=0.2, texture_size=0.5,
                    camera=((0.0, -3.6, 2.1), 58.0)),  # from above its edge: the sheet, not a sliver
}
CLOUD_ALPHA = 0.5


def build_cloud(name: str, world: str, resolution: int) -> bpy.types.Scene:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    spec = CLOUDS[name]
    if "spheres" in spec:
        parts = []
        for centre, radius in spec["spheres"]:
            bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=4, radius=radius, location=centre)
            parts.append(bpy.context.active_object)
        with bpy.context.temp_override(active_object=parts[0], selected_editable_objects=parts):
            bpy.ops.object.join()
        shape = parts[0]
    else:
        bpy.ops.mesh.primitive_cube_add(size=1.0)
        shape = bpy.context.active_object
        shape.scale = spec["box"]
    shape.hide_render = True
    volume = bpy.data.objects.new(name, bpy.data.volumes.new(name))
    scene.collection.objects.link(volume)
    to_volume = volume.modifiers.new("to volume", "MESH_TO_VOLUME")
    to_volume.object = shape
    to_volume.resolution_mode = "VOXEL_SIZE"
    to_volume.voxel_size = 0.04
    to_volume.interior_band_width = 0.2
    texture = bpy.data.textures.new("billows", "CLOUDS")
    texture.noise_scale = spec["texture_size"]
    texture.noise_depth = 3
    displace = volume.modifiers.new("billows", "VOLUME_DISPLACE")
    displace.texture = texture
    displace.strength = spec["displace"]
    material = bpy.data.materials.new("white cloud")
    material.use_nodes = True
    nodes = material.node_tree.nodes
    nodes.clear()
    principled = nodes.new("ShaderNodeVolumePrincipled")
    principled.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    principled.inputs["Density"].default_value = spec["density"]
    principled.inputs["Anisotropy"].default_value = 0.85
    output = nodes.new("ShaderNodeOutputMaterial")
    material.node_tree.links.new(principled.outputs[0], output.inputs["Volume"])
    volume.data.materials.append(material)
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy = 3.0
    sun.data.angle = 0.0
    sun.rotation_euler = (math.radians(50.0), 0.0, math.radians(35.0))
    scene.collection.objects.link(sun)
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    camera.data.lens = 50.0
    location, tilt = spec["camera"]
    camera.location = location
    camera.rotation_euler = (math.radians(tilt), 0.0, 0.0)
    scene.collection.objects.link(camera)
    scene.camera = camera
    scene.render.resolution_x = scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    scene.world = bpy.data.worlds.new(world)
    scene.world.use_nodes = True
    background = scene.world.node_tree.nodes["Background"]
    background.inputs["Color"].default_value = (*WORLDS[world], 1.0)
    background.inputs["Strength"].default_value = 1.0
    return scene


def cycles_image(scene: bpy.types.Scene, path: Path, samples: int, seed: int,
                 threads: int) -> tuple[np.ndarray, float | None]:
    """Cycles' render of `scene` (kept at `path` and reused) and its seconds (None if reused)."""
    if path.is_file():
        return read_exr(path), None
    use_reference_settings(scene, samples, seed, CYCLES_BOUNCES, threads)
    partial = path.with_name(path.stem + ".partial.exr")  # renamed once complete: a cancelled run keeps nothing
    scene.render.filepath = str(partial)
    started = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    seconds = time.perf_counter() - started
    partial.replace(path)
    return read_exr(path), seconds


def measure(args: argparse.Namespace, cloud: str, world: str) -> dict:
    name = f"blender_{cloud}_{world}"
    scene = build_cloud(cloud, world, args.resolution)
    bpy.ops.wm.save_as_mainfile(filepath=str(args.out / f"{name}.blend"))
    reference, seconds = cycles_image(scene, args.out / f"{name}_cycles_{args.reference_samples}.exr",
                                      args.reference_samples, 0, args.threads)
    independent, _ = cycles_image(scene, args.out / f"{name}_cycles_{args.noise_samples}_seed7.exr",
                                  args.noise_samples, 7, args.threads)
    exported = export_scene(bpy.context, args.out / name, "rpnn", args.samples, 0, 16384)
    scene_file = load_scene_file(exported.scene_path)
    render_scene = build_render_scene(scene_file)
    traced = render_path_traced(render_scene, args.noise_samples, 3, 16384)
    cloud_pixels = traced.rgba[..., 3] > CLOUD_ALPHA
    rgb = reference[..., :3].astype(np.float64)
    row = {"case": name, "cloud": cloud, "world": world, "size_mfp": cloud_size_mfp(render_scene),
           "cycles_seconds": seconds, "cloud_pixels": int(cloud_pixels.sum()), "export_warnings": exported.warnings,
           "path_tracer_mean_ratio": float(traced.rgba[..., :3][cloud_pixels].mean() / rgb[cloud_pixels].mean())}
    noise = reference_relmse_noise(args, reference, independent, mask=cloud_pixels)
    row["reference_relmse_noise"] = noise
    return {**row, **rpnn_row(args, scene_file, render_scene, name, reference, independent, noise, mask=cloud_pixels)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench-out/blender_clouds"))
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--samples", type=int, default=256, help="RPNN samples per pixel")
    parser.add_argument("--reference-samples", type=int, default=1024, help="Cycles samples of the reference")
    parser.add_argument("--noise-samples", type=int, default=64,
                        help="samples of the second Cycles image (the reference's noise) and of our path tracer")
    parser.add_argument("--model", type=Path, help="model file (default: the shipped one each scene needs)")
    parser.add_argument("--clouds", type=name_list(CLOUDS, "cloud"), default=list(CLOUDS),
                        help="comma-separated: " + ", ".join(CLOUDS))
    parser.add_argument("--worlds", type=name_list(WORLDS, "world"), default=list(WORLDS),
                        help="comma-separated: " + ", ".join(WORLDS))
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])
    args.references_only = False
    set_threads(args.threads)
    args.out = args.out.resolve()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    print(f"{'case':<24} {'model':<28} {'mean ratio':>10} {'relMSE':>8} {'FLIP':>6}  targets", flush=True)
    for cloud in args.clouds:
        for world in args.worlds:
            row = measure(args, cloud, world)
            rows.append(row)
            print_row(row, 24)
            print(f"  {row['size_mfp']:.0f} mfp, path tracer / Cycles {row['path_tracer_mean_ratio']:.4f}, "
                  f"reference noise {row['reference_relmse_noise']:.4f}", flush=True)
    with atomic_path(args.out / "blender_clouds.json") as tmp:
        tmp.write_text(json.dumps({"cases": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
