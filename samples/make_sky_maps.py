"""Bake the Sky Texture maps of `python -m rpnn.bench.sky_targets` (run with the bpy wheel):

    .venv/bin/python samples/make_sky_maps.py [folder, default samples/skies]

Blender 5.0's default Sky Texture (Multiple Scattering; Blender's defaults for sun size
0.545 degrees, sun intensity 1, altitude 100 m, air, aerosol and ozone density 1) with
the sun raised to 30 degrees elevation at rotation 0, Background strength 1, baked by
the add-on's own bake (rpnn_addon.export.world.bake_world: Cycles, 64 samples per pixel,
box filter) at 256 x 128 pixels, twice: with the sun disc (sky_texture_disc.exr) and
without it (sky_texture_no_disc.exr). The bench lights a cloud by the first alone, or by
the second plus a sun lamp that carries what the first has more: the difference of the
two maps, integrated over the sphere (docs/sky.md, "Targets").
"""

import math
import sys
from pathlib import Path

import bpy

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from rpnn_addon.export.world import bake_world  # noqa: E402

WIDTH = 256
SUN_ELEVATION_DEGREES = 30.0
MAPS = {"sky_texture_disc.exr": True, "sky_texture_no_disc.exr": False}


def main() -> None:
    folder = Path(sys.argv[1]) if len(sys.argv) > 1 else REPO / "samples" / "skies"
    folder.mkdir(parents=True, exist_ok=True)
    for name, disc in MAPS.items():
        world = bpy.data.worlds.new(name)
        world.use_nodes = True
        tree = world.node_tree
        sky = tree.nodes.new("ShaderNodeTexSky")
        sky.sky_type = "MULTIPLE_SCATTERING"
        sky.sun_disc = disc
        sky.sun_elevation = math.radians(SUN_ELEVATION_DEGREES)
        tree.links.new(sky.outputs["Color"], tree.nodes["Background"].inputs["Color"])
        bake_world(world, folder / name, WIDTH)
        print(f"wrote {folder / name}")


if __name__ == "__main__":
    main()
