"""A drifting, slowly growing cumulus as a VDB sequence, and a .blend that renders it with RPNN.

    .venv/bin/python samples/make_vdb_sequence.py --out out/sequence --frames 12
    .venv/bin/python samples/make_vdb_sequence.py --out out/sun --frames 12 --animate sun

Writes OUT/cloud_0001.vdb ... (one grid per frame; with --animate sun or camera one
grid for all frames) and OUT/sequence.blend: the Volume object reads the files as an
image sequence, a sun and a camera (the sun turning or the camera orbiting with
--animate), the RPNN render engine, and EXR output to OUT/frames/####.exr. Render it
with Blender's own command line (`blender -b OUT/sequence.blend -a`) or, with the
bpy wheel, `.venv/bin/python samples/render_rpnn.py --blend OUT/sequence.blend --animation`.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from rpnn.volume.procedural import CloudShape, cumulus
from rpnn.volume.vdb import write_float_grid

REPO = Path(__file__).resolve().parents[1]
SPAN = 4.0  # the cloud's grid spans 4 units, as the sample cumulus


def evolving_cloud(resolution: int, frames: int, seed: int = 7) -> list[np.ndarray]:
    """The frames of a cumulus drifting along +x by a quarter of its width over the
    sequence while its edges grow: sub-voxel shifts by linear interpolation."""
    margin = resolution // 4
    base = np.zeros((resolution + margin, resolution, resolution), dtype=np.float32)
    base[:resolution] = cumulus(CloudShape(resolution=resolution), seed)
    sequence = []
    for frame in range(frames):
        t = frame / max(frames - 1, 1)
        shift = t * margin
        whole, part = int(shift), shift - int(shift)
        moved = (1.0 - part) * np.roll(base, whole, axis=0) + part * np.roll(base, whole + 1, axis=0)
        sequence.append(np.clip(moved, 0.0, 1.0) ** (1.0 - 0.3 * t))  # denser edges as it grows
    return sequence


def write_grids(out: Path, frames: int, resolution: int, animate: str) -> Path:
    """The VDB files; returns the first."""
    voxel = SPAN / resolution
    grids = evolving_cloud(resolution, frames) if animate == "cloud" else evolving_cloud(resolution, 1)
    for index, grid in enumerate(grids, start=1):
        write_float_grid(out / f"cloud_{index:04d}.vdb", "density", grid, voxel_size=voxel)
    return out / "cloud_0001.vdb"


def build_blend(out: Path, first_vdb: Path, frames: int, animate: str, resolution: tuple[int, int],
                samples: int) -> Path:
    import bpy
    from mathutils import Euler

    sys.path.insert(0, str(REPO))
    import rpnn_addon

    if not hasattr(bpy.types, "RPNN_OT_render"):
        rpnn_addon.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    data = bpy.data.volumes.new("cloud")
    data.filepath = str(first_vdb)
    if animate == "cloud":
        data.is_sequence = True
        data.frame_duration = frames
    cloud = bpy.data.objects.new("cloud", data)
    cloud.location = (-SPAN / 2, -SPAN / 2, -SPAN / 2)
    scene.collection.objects.link(cloud)
    material = bpy.data.materials.new("cloud")
    material.use_nodes = True
    for node in [n for n in material.node_tree.nodes if n.bl_idname != "ShaderNodeOutputMaterial"]:
        material.node_tree.nodes.remove(node)  # no surface shader: only the volume renders
    volume = material.node_tree.nodes.new("ShaderNodeVolumePrincipled")
    # The shipped models' phase function and albedo; 12 per unit as the sample cumulus.
    volume.inputs["Anisotropy"].default_value = 0.857
    volume.inputs["Color"].default_value = (0.99, 0.99, 0.99, 1.0)
    volume.inputs["Density"].default_value = 12.0
    output = material.node_tree.nodes["Material Output"]
    material.node_tree.links.new(volume.outputs[0], output.inputs["Volume"])
    data.materials.append(material)

    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy = 3.0
    sun.data.angle = math.radians(0.526)
    scene.collection.objects.link(sun)
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    scene.collection.objects.link(camera)
    scene.camera = camera
    # The camera orbits (or stays) on a pivot at the origin, 8 units out, looking slightly up.
    pivot = bpy.data.objects.new("orbit", None)
    scene.collection.objects.link(pivot)
    camera.parent = pivot
    camera.location = (0.0, -8.0, -0.2)
    camera.rotation_euler = Euler((math.radians(93.0), 0.0, 0.0))
    sun.rotation_euler = Euler((math.radians(45.0), 0.0, math.radians(120.0)))
    scene.frame_start, scene.frame_end = 1, frames
    if animate in ("sun", "camera"):
        bpy.context.preferences.edit.keyframe_new_interpolation_type = "LINEAR"  # a steady 2 degrees per frame
        turning = sun if animate == "sun" else pivot
        start = turning.rotation_euler.z
        for frame, turn in ((1, 0.0), (frames, math.radians(2.0 * (frames - 1)))):
            turning.rotation_euler.z = start + turn
            turning.keyframe_insert("rotation_euler", index=2, frame=frame)

    scene.render.engine = "RPNN"
    scene.rpnn.method = "RPNN"
    scene.rpnn.samples = samples
    scene.rpnn.use_animated_seed = True
    scene.render.resolution_x, scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.view_settings.view_transform = "Standard"
    scene.render.filepath = str(out / "frames" / "####")
    blend = out / "sequence.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    return blend


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--frames", type=int, default=12)
    parser.add_argument("--grid", type=int, default=64, help="voxels along each axis")
    parser.add_argument("--animate", choices=("cloud", "sun", "camera"), default="cloud")
    parser.add_argument("--resolution", type=int, nargs=2, default=(96, 72), metavar=("WIDTH", "HEIGHT"))
    parser.add_argument("--samples", type=int, default=8)
    args = parser.parse_args()
    if args.frames < 3:
        print("make_vdb_sequence: error: --frames must be 3 or more", file=sys.stderr)
        return 2
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    first = write_grids(out, args.frames, args.grid, args.animate)
    blend = build_blend(out, first, args.frames, args.animate, tuple(args.resolution), args.samples)
    print(f"wrote {blend} and its VDBs in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
