"""Build a .blend of a sample cloud scene (run with the bpy wheel):

    .venv/bin/python samples/make_demo_blend.py out/demo.blend [scene name, default congestus]

The scene file samples/scenes/<name>.json (samples/make_samples.py) is turned into
Blender objects with the same mapping the Cycles reference uses
(backend/rpnn/cycles/blender_scene.py). `make demo` renders the congestus, a cloud of the
`towering` generator (rpnn.volume.generators).
"""

import json
import sys
from pathlib import Path

import bpy

from rpnn.cycles.blender_scene import build

HERE = Path(__file__).resolve().parent
DEFAULT_SCENE = "congestus"


def main() -> None:
    target = Path(sys.argv[1]).resolve()
    name = sys.argv[2] if len(sys.argv) > 2 else DEFAULT_SCENE
    scene_file = json.loads((HERE / "scenes" / f"{name}.json").read_text())
    for volume in scene_file["volumes"]:
        volume["vdb"] = str((HERE / "scenes" / volume["vdb"]).resolve())
    render = scene_file["render"]
    build(scene_file, render["samples"], render["seed"], render["max_bounces"], threads=0)
    bpy.context.scene.render.threads_mode = "AUTO"
    target.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(target), relative_remap=False)
    print(f"wrote {target}")


if __name__ == "__main__":
    main()
