"""Headless RPNN render through the Blender add-on.

    blender --background scene.blend --python samples/render_rpnn.py -- --method rpnn --samples 16 --output out.exr
    python samples/render_rpnn.py --blend scene.blend --method path_trace --samples 16 --output out.exr
    python samples/render_rpnn.py --blend scene.blend --animation

The second form uses the `bpy` wheel. --animation renders the scene's frame range with
the RPNN render engine into its own output settings (what `blender -b scene.blend -a`
does with the extension installed) and prints the seconds per frame. The add-on is used as installed; if it is not
installed, it is loaded from this repository. The backend command comes from the
add-on preferences or $RPNN_BACKEND. Exit status 1 with the operator's message on
failure.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import bpy

REPO = Path(__file__).resolve().parents[1]
METHODS = {"auto": "AUTO", "rpnn": "RPNN", "path_trace": "PATH_TRACE", "path-trace": "PATH_TRACE"}


def _arguments() -> argparse.Namespace:
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(description="Render the scene's volumes with RPNN through the add-on.")
    parser.add_argument("--blend", type=Path, help="open this .blend first (needed with the bpy wheel)")
    parser.add_argument("--method", choices=sorted(METHODS), default="rpnn")
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--explicit-bounces",
                        help="RPNN: scatterings path-traced before the network, or auto (default: the scene's "
                             "setting)")
    parser.add_argument("--output", type=Path, help="the EXR to write (required without --animation)")
    parser.add_argument("--animation", action="store_true",
                        help="render the frame range with the RPNN engine and the scene's own settings and output")
    parser.add_argument("--preview", type=Path, help="also save a PNG with the scene's view transform")
    return parser.parse_args(argv)


def _ensure_addon() -> None:
    if hasattr(bpy.types, "RPNN_OT_render"):
        return
    sys.path.insert(0, str(REPO))
    import rpnn_addon

    rpnn_addon.register()


def _render_animation() -> int:
    scene = bpy.context.scene
    scene.render.engine = "RPNN"
    times: dict[str, list[float]] = {"pre": [], "post": []}
    bpy.app.handlers.render_pre.append(lambda *_: times["pre"].append(time.perf_counter()))
    bpy.app.handlers.render_post.append(lambda *_: times["post"].append(time.perf_counter()))
    try:
        bpy.ops.render.render(animation=True)
    except RuntimeError as exc:
        print(f"render_rpnn: error: {str(exc).strip()}", file=sys.stderr)
        return 1
    seconds = [post - pre for pre, post in zip(times["pre"], times["post"])]
    if seconds:
        print(f"render_rpnn: {len(seconds)} frames, seconds per frame: median {statistics.median(seconds):.2f}, "
              f"min {min(seconds):.2f}, max {max(seconds):.2f}")
    return 0


def main() -> int:
    args = _arguments()
    if args.blend is not None:
        if not args.blend.is_file():
            print(f"render_rpnn: error: '{args.blend}' does not exist", file=sys.stderr)
            return 1
        bpy.ops.wm.open_mainfile(filepath=str(args.blend))
    _ensure_addon()
    if args.animation:
        return _render_animation()
    if args.output is None:
        print("render_rpnn: error: give --output (the EXR to write) or --animation", file=sys.stderr)
        return 1
    if args.explicit_bounces is not None:
        settings = bpy.context.scene.rpnn
        settings.explicit_bounces_auto = args.explicit_bounces == "auto"
        if not settings.explicit_bounces_auto:
            if not args.explicit_bounces.isdigit():
                print(f"render_rpnn: error: --explicit-bounces is {args.explicit_bounces!r}: use auto or a count "
                      "of 0 or more", file=sys.stderr)
                return 1
            settings.explicit_bounces = int(args.explicit_bounces)
    output = args.output.resolve()
    try:
        result = bpy.ops.rpnn.render(method=METHODS[args.method], samples=args.samples, filepath=str(output))
    except RuntimeError as exc:
        print(f"render_rpnn: error: {str(exc).strip()}", file=sys.stderr)
        return 1
    if result != {"FINISHED"}:
        print("render_rpnn: error: the render did not finish", file=sys.stderr)
        return 1
    if args.preview is not None:
        scene = bpy.context.scene
        image = bpy.data.images.load(str(output), check_existing=False)
        scene.render.image_settings.file_format = "PNG"
        scene.render.image_settings.color_depth = "8"
        scene.render.image_settings.color_mode = "RGB"
        image.save_render(str(args.preview.resolve()), scene=scene)
        bpy.data.images.remove(image)
    print(f"render_rpnn: wrote {output}" + (f" and {args.preview}" if args.preview else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
