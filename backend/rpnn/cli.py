"""The `rpnn` command: render, compare, bench.

Errors are printed as one clear message (what is wrong, how to fix it) and the
command exits with status 2; Ctrl-C / SIGTERM cancel with status 130, leaving any
earlier output file untouched.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path

from . import __version__
from .errors import RpnnError


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rpnn", description="RPNN cloud rendering backend.")
    parser.add_argument("--version", action="version", version=f"rpnn {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    render = sub.add_parser("render", help="render a scene file to an OpenEXR image",
                            description="Render a scene file (see docs/scene-format.md) to float32 RGBA OpenEXR.")
    render.add_argument("scene", type=Path, help="scene file (.json)")
    render.add_argument("-o", "--output", type=Path, required=True, help="output .exr path")
    render.add_argument("--preview", type=Path, help="also write an sRGB PNG preview here")
    render.add_argument("--method", choices=("path_trace", "rpnn"), help="override the scene's render.method")
    render.add_argument("--model", type=Path, help="RPNN model file for --method rpnn (default: the shipped model)")
    render.add_argument("--samples", type=_positive_int, help="override samples per pixel")
    render.add_argument("--seed", type=int, help="override the random seed")
    render.add_argument("--max-bounces", type=int, help="override the maximum number of scattering bounces")
    render.add_argument("--threads", type=_positive_int, help="CPU threads (default: all cores)")
    render.add_argument("--progress", choices=("bar", "lines", "none"), default="bar",
                        help="progress on stderr: a bar, JSON lines for other programs, or nothing")

    compare = sub.add_parser("compare", help="error metrics of an image against a reference",
                             description="relMSE (eps 0.01), mean HDR-FLIP and mean ratio of TEST against REFERENCE.")
    compare.add_argument("test", type=Path)
    compare.add_argument("reference", type=Path)
    compare.add_argument("--diff", type=Path, help="write the signed difference image (EXR)")
    compare.add_argument("--json", action="store_true", help="print the metrics as JSON")

    bench = sub.add_parser("bench", help="benchmarks that print ratios against a baseline run side by side")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    pt = bench_sub.add_parser("pt", help="our path tracer vs Cycles at equal error",
                              description="Render a scene with our path tracer and with Cycles (same machine, "
                                          "same thread count) over a ladder of sample counts, measure relMSE "
                                          "against each renderer's high-sample reference, and print the "
                                          "equal-error time ratio ours/Cycles, paths per second and peak memory.")
    pt.add_argument("--scene", type=Path, help="scene file (default: the bundled sample cloud)")
    pt.add_argument("--ladder", default="1,2,4,8,16,32", help="comma-separated samples per pixel")
    pt.add_argument("--reference-samples", type=_positive_int, default=1024)
    pt.add_argument("--threads", type=_positive_int, default=os.cpu_count() or 1)
    pt.add_argument("--resolution", type=_positive_int, help="override the image width (height keeps the aspect)")
    pt.add_argument("--out", type=Path, default=Path("bench-out"), help="folder for images and the CSV")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        if args.command == "render":
            from .commands import render_command
            render_command(args)
        elif args.command == "compare":
            from .commands import compare_command
            compare_command(args)
        elif args.command == "bench" and args.bench == "pt":
            from .bench.pt import bench_pt
            bench_pt(args)
    except RpnnError as exc:
        print(f"rpnn: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rpnn: cancelled; no output written", file=sys.stderr)
        return 130
    return 0



if __name__ == "__main__":
    sys.exit(main())
