"""The `rpnn` command: render, compare, bench.

Errors are printed as one clear message (what is wrong, how to fix it) and the
command exits with status 2; Ctrl-C / SIGTERM cancel with status 130, leaving any
earlier output file untouched.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
from pathlib import Path

from . import __version__
from .atomic import full_disk_message
from .errors import RpnnError
from .process import tune_for_rendering, use_kernel_cache_of_these_sources
from .scene.schema import MAX_COUNT, MAX_SEED  # the scene file's ranges hold for the options too


def _int_from(low: int, high: int, high_text: str = ""):
    """An argparse type: an integer from `low` to `high` (printed as `high_text` if given)."""
    def parse(text: str) -> int:
        value = int(text)
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be from {low} to {high_text or high}, got {value}")
        return value
    parse.__name__ = "integer"  # argparse's "invalid integer value: 'x'"
    return parse


_positive_int = _int_from(1, MAX_COUNT)
_non_negative_int = _int_from(0, MAX_COUNT)
_seed = _int_from(0, MAX_SEED, "2^63 - 1")


def _positive_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def _positive_or_inf(text: str) -> float:
    value = float(text)
    if math.isnan(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a number > 0 or inf, got {text}")
    return value


def _generator_list(text: str) -> list[str]:
    from .volume.generators import GENERATORS

    names = list(GENERATORS) if text == "all" else [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in GENERATORS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown generator {', '.join(unknown) or text!r}; choose from "
                                         f"{', '.join(GENERATORS)} or all")
    return names


def _albedo_list(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of numbers: {text!r}") from None
    if not all(0.0 < v <= 1.0 for v in values):
        raise argparse.ArgumentTypeError(f"albedos must be in (0, 1], got {text}")
    return values


def _non_negative_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value) or value < 0.0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def _file_type(suffix: str):
    """A path ending in `suffix` (case-insensitive): the format written is the one its name says."""
    def parse(text: str) -> Path:
        path = Path(text)
        if path.suffix.lower() != suffix:
            raise argparse.ArgumentTypeError(f"'{text}' must end in {suffix} (the file is written as "
                                             f"{suffix[1:].upper()})")
        return path
    parse.__name__ = f"{suffix[1:]} path"
    return parse


def _bounces(text: str) -> int | str:
    """'auto' or a count >= 0."""
    if text == "auto":
        return text
    try:
        return _non_negative_int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be auto or a count >= 0, got {text!r}") from None


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rpnn", description="RPNN cloud rendering backend.")
    parser.add_argument("--version", action="version", version=f"rpnn {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    render = sub.add_parser("render", help="render a scene file to an OpenEXR image",
                            description="Render a scene file (see docs/scene-format.md) to float32 RGBA OpenEXR.")
    render.add_argument("scene", type=Path, help="scene file (.json)")
    render.add_argument("-o", "--output", type=_file_type(".exr"), required=True, help="output .exr path")
    render.add_argument("--preview", type=_file_type(".png"), help="also write an sRGB PNG preview here (.png)")
    render.add_argument("--method", choices=("auto", "path_trace", "rpnn"),
                        help="override the scene's render.method (its default: auto, the method predicted to reach "
                             "the path tracer's noise at --samples fastest; the choice and its reason are printed "
                             "and recorded in the EXR, see docs/benchmarks.md)")
    render.add_argument("--model", type=Path, help="RPNN model file for --method rpnn or auto (default: the shipped "
                                                   "model)")
    render.add_argument("--fallback-paths", type=_non_negative_int, default=4,
                        help="RPNN: path-traced L_i paths for each sample whose descriptor is outside the model's "
                             "training distribution (0: no fallback)")
    render.add_argument("--direct-samples", type=_positive_int, default=8,
                        help="RPNN: path-traced samples of the direct sun and sky (and the explicit bounces) per "
                             "network sample (default 8). With explicit bounces and more than 1: half this many (at "
                             "least 1) in every pixel, with a forced first scattering where any pilot ray missed the "
                             "cloud (its halo and edges); else this many in every pixel, delta tracked. 1: both terms "
                             "share one collision (with 0 explicit bounces: the paper's estimator)")
    render.add_argument("--explicit-bounces", type=_bounces, default="auto",
                        help="RPNN: scatterings path-traced before the network takes over (0: the paper's estimator, "
                             "smoothest at low sample counts; 1: the network queried one bounce later, less biased, "
                             "noisier; auto, the default: 1 with a conditioned model such as the general one, else 1 from "
                             "128 samples per pixel on and 0 below; see docs/rpnn.md)")
    render.add_argument("--samples", type=_positive_int, help="override samples per pixel")
    render.add_argument("--seed", type=_seed, help="override the random seed (0 to 2^63 - 1)")
    render.add_argument("--max-bounces", type=_non_negative_int,
                        help="path tracing: override the scene's render.max_bounces (scatter vertices 0..N are "
                             "shaded; 0: single scattering). RPNN ignores it: its path-traced orders follow "
                             "--explicit-bounces, its fallback paths the model's training setting")
    render.add_argument("--threads", type=_positive_int, help="CPU threads (default: all cores)")
    render.add_argument("--max-memory", type=_positive_float, metavar="GIB",
                        help="memory limit in GiB (2^30 bytes) for the image and the volumes' dense grids, "
                             "checked before they are allocated (default: the available memory, MemAvailable)")
    render.add_argument("--progress", choices=("bar", "lines", "none"), default="bar",
                        help="progress on stderr: a bar, JSON lines for other programs, or nothing")
    render.add_argument("--denoise", choices=("off", "oidn"), default="off",
                        help="denoise the image with Open Image Denoise (HDR, albedo guide; alpha as rendered) "
                             "before writing it; recorded in the EXR header and the JSON line (see docs/denoise.md)")

    sub.add_parser("serve", help="render `rpnn render` requests read from stdin in one process",
                   description="Read one JSON list of `rpnn render` arguments per line from stdin, render each, "
                               "and answer each with one JSON line on stdout (the render's summary, or "
                               "{\"error\": ...}). For the Blender render engine: torch and the kernels load once "
                               "for all frames. Ends when stdin closes.")
    compare = sub.add_parser("compare", help="error metrics of an image against a reference",
                             description="relMSE (eps 0.01), mean HDR-FLIP and mean ratio of TEST against REFERENCE.")
    compare.add_argument("test", type=Path)
    compare.add_argument("reference", type=Path)
    compare.add_argument("--diff", type=_file_type(".exr"), help="write the signed difference image (.exr)")
    compare.add_argument("--json", action="store_true", help="print the metrics as JSON")

    datagen = sub.add_parser("datagen", help="generate RPNN training data (descriptor, L_i) on procedural clouds",
                             description="Write shards of (descriptor, L_i) pairs, one random cloud per shard, "
                                         "into OUT. Resumable: existing shards are kept.")
    datagen.add_argument("out", type=Path, help="folder for the shards")
    datagen.add_argument("--split", choices=("train", "validation"), default="train",
                         help="disjoint cloud seeds for training and validation")
    datagen.add_argument("--shards", type=_positive_int, default=100)
    datagen.add_argument("--points-per-shard", type=_positive_int, default=256)
    datagen.add_argument("--paths-per-point", type=_positive_int, default=512,
                         help="paths per L_i target (the cap with --relative-ci)")
    datagen.add_argument("--relative-ci", type=_positive_float,
                         help="target relative 95%% half-width per point, e.g. 0.02 (default: fixed path count)")
    datagen.add_argument("--resolution", type=_positive_int, default=64, help="training cloud grid size")
    datagen.add_argument("--cloud-size-mfp", type=_positive_float, nargs=2, metavar=("LOW", "HIGH"),
                         default=(10.0, 200.0), help="cloud extent in mean free paths, log-uniform (default 10 200)")
    datagen.add_argument("--max-bounces", type=_non_negative_int, default=256,
                         help="scatterings per path after the point (default 256; dense white clouds need more)")
    datagen.add_argument("--min-albedo", type=_positive_float,
                         help="conditioned data: per-shard albedos from this up to 1.0 and per-shard g "
                              "(default: albedo 0.99 and g 0.857 throughout)")
    datagen.add_argument("--phase-g", type=float, nargs=2, metavar=("LOW", "HIGH"), default=(0.0, 0.95),
                         help="Henyey-Greenstein g range of conditioned data (default 0 0.95)")
    datagen.add_argument("--threads", type=_positive_int,
                         help="CPU threads of the one process (default: all cores); with --jobs above 1 each "
                              "worker uses one thread and this is ignored")
    datagen.add_argument("--jobs", type=_positive_int, metavar="N",
                         help="N worker processes, each making whole shards on one thread (default 1: this "
                              "process alone, its --threads sharing each shard); the same shards as with 1. After a "
                              "start-up of seconds (each worker loads torch and the kernels) 1.3-2x as fast on 2 "
                              "cores (docs/rpnn.md, \"Thread scaling\"); not with --ray")
    datagen.add_argument("--ray", metavar="ADDRESS",
                         help="run the shards as tasks on the Ray cluster at ADDRESS (host:port, or auto: the "
                              "one started on this machine); the same shards as without; needs the [cluster] "
                              "extra (docs/cluster.md)")

    train = sub.add_parser("train", help="train an RPNN model on datagen shards",
                           description="Train the progressive-feeding network with Adam on the log loss. "
                                       "Resumable from OUT/checkpoint; writes OUT/model.safetensors + .json "
                                       "and OUT/loss.png.")
    train.add_argument("data", type=Path, help="training shards (rpnn datagen --split train)")
    train.add_argument("validation", type=Path, help="validation shards (rpnn datagen --split validation)")
    train.add_argument("out", type=Path, help="folder for checkpoints, the model and the loss curve")
    train.add_argument("--levels", type=_positive_int, default=10)
    train.add_argument("--width", type=_positive_int, default=200)
    train.add_argument("--batch", type=_positive_int, default=1000)
    train.add_argument("--learning-rate", type=_positive_float, default=1e-3, help="Adam's rate at the start")
    train.add_argument("--final-learning-rate", type=_positive_float, default=1e-5,
                       help="the rate at the last step (cosine decay; equal to --learning-rate for a constant rate)")
    train.add_argument("--epochs", type=_positive_int, default=20)
    train.add_argument("--loss", choices=("log", "gamma"), default="log",
                       help="log: squared error of log(1 + L_i), whose optimum is the geometric mean of the noisy "
                            "targets; gamma: the Gamma deviance of 1 + L_i, whose optimum is their mean")
    train.add_argument("--seed", type=_seed, default=0, help="seed of the initial weights and the batch order")
    train.add_argument("--minutes", type=_non_negative_float, help="stop after this much training time (resumable)")
    # The shipped networks are too small for torch's threads to pay: on the 2-core
    # development machine 2 epochs of k6-w64 took 0.2 min on 1 thread, 0.5 min on 2.
    train.add_argument("--threads", type=_positive_int, default=1,
                       help="CPU threads (default 1: faster than more for the shipped network sizes; "
                            "run several trainings at once instead, as samples/train_models.sh does)")
    train.add_argument("--dist-backend", choices=("gloo", "nccl"),
                       help="under torchrun (several data-parallel processes, docs/cluster.md): the "
                            "torch.distributed backend (default: nccl with CUDA GPUs, else gloo)")

    calibrate = sub.add_parser("calibrate", help="fit a model's out-of-distribution detector on its training data",
                               description="Fit the training-descriptor distribution that lets the RPNN renderer "
                                           "path-trace samples outside it (rpnn train does this itself; use "
                                           "this for older models). Rewrites MODEL and its .json.")
    calibrate.add_argument("model", type=Path, help="model .safetensors")
    calibrate.add_argument("data", type=Path, help="the model's training shards")
    calibrate.add_argument("validation", type=Path, help="validation shards (reports their flagged fraction)")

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
    rp = bench_sub.add_parser("rpnn", help="RPNN accuracy vs model size vs time on validation clouds",
                              description="Render validation clouds (never seen in training) with each model over "
                                          "a ladder of samples and with our path tracer; error against a converged "
                                          "path-traced reference; CSV, JSON and a PNG chart per scene.")
    rp.add_argument("--models", type=Path, nargs="*", help="model files (default: the shipped models)")
    rp.add_argument("--clouds", type=_positive_int, default=1, help="validation clouds per generator and albedo")
    rp.add_argument("--generators", type=_generator_list, default="all",
                    help="comma-separated cloud generators (rpnn.volume.generators), or all (the default, the "
                         "held-out one included); each is reported separately")
    rp.add_argument("--albedos", type=_albedo_list, default="0.99,1.0",
                    help="comma-separated albedos: every cloud is rendered at each")
    rp.add_argument("--resolution", type=_positive_int, default=128)
    rp.add_argument("--cloud-size-mfp", type=_positive_float, default=100.0, help="cloud extent in mean free paths")
    rp.add_argument("--ladder", default="1,2,4,8", help="RPNN samples per pixel")
    rp.add_argument("--pt-ladder", default="16,64,256", help="path tracer samples per pixel")
    rp.add_argument("--reference-samples", type=_positive_int, default=2048)
    rp.add_argument("--explicit-bounces", type=_non_negative_int, default=0,
                    help="the RPNN renderer's explicit bounces (as in rpnn render)")
    rp.add_argument("--threads", type=_positive_int)
    rp.add_argument("--out", type=Path, default=Path("bench-out/rpnn"))
    chart = bench_sub.add_parser("chart", help="error vs time of every method on the benchmark scenes",
                                 description="For each benchmark scene (thin, medium, dense, backlit, grazing sun, "
                                             "hard-edged box): a converged path-traced reference, then our path "
                                             "tracer, Cycles and the RPNN (every model; the default also without "
                                             "its out-of-distribution fallback) over sample ladders. Writes "
                                             "chart.csv, chart.json, chart.md (summary: equal-error speed-ups, "
                                             "error floors) and a log-log PNG per scene.")
    chart.add_argument("--scenes", type=Path, nargs="*", help="scene files (default: samples/bench/*.json)")
    chart.add_argument("--models", type=Path, nargs="*",
                       help="model files (default: the shipped ones; the first is then the default model)")
    chart.add_argument("--resolution", type=_positive_int, help="override the image width (height keeps the aspect)")
    chart.add_argument("--resolutions", help="comma-separated image widths, every scene at each (e.g. 128,512)")
    chart.add_argument("--optical-depth-sweep", action="store_true",
                       help="add one validation cloud at albedo 1.0 and density x1, x5, x20, with references "
                            "that do not truncate paths (bounce limit 100000; the bias left is reported)")
    chart.add_argument("--reference-samples", type=_positive_int, default=8192)
    chart.add_argument("--pt-ladder", default="1,4,16,64,256,1024", help="path tracer samples per pixel")
    chart.add_argument("--cycles-ladder", default="1,4,16,64,256,1024", help="Cycles samples per pixel")
    chart.add_argument("--rpnn-ladder", default="1,2,4,8,16,32,64,128", help="RPNN samples per pixel")
    chart.add_argument("--no-cycles", action="store_true", help="leave Cycles out (no bpy / Blender available)")
    chart.add_argument("--cycles-voxel-thickness", type=_positive_or_inf, default=None, metavar="MFP",
                       help="refine Cycles' copy of a grid until its densest voxel is at most MFP mean free paths "
                            "across (Cycles reads thicker voxels brighter; inf: off; default: "
                            "rpnn.cycles.fine_grid.CYCLES_VOXEL_THICKNESS, 3)")
    chart.add_argument("--resummarize", action="store_true",
                       help="only recompute the summary, tables and charts from OUT/chart.csv (no rendering)")
    chart.add_argument("--threads", type=_positive_int, default=os.cpu_count() or 1)
    chart.add_argument("--out", type=Path, default=Path("bench-out/chart"),
                       help="folder for the results (references are cached here)")
    flicker = bench_sub.add_parser("flicker", help="frame-to-frame flicker of the RPNN vs path tracing at equal time",
                                   description="Render a moving-sun and a moving-camera sequence with the RPNN, with "
                                               "our path tracer at equal time and at many samples; report each "
                                               "one's temporal noise (second differences over frames). Writes "
                                               "flicker.csv, flicker.json and frame strips.")
    flicker.add_argument("--scene", type=Path, help="scene file (default: samples/bench/medium.json)")
    flicker.add_argument("--model", type=Path, help="RPNN model (default: the one the scene needs)")
    flicker.add_argument("--frames", type=_positive_int, default=12)
    flicker.add_argument("--step", type=float, default=2.0, help="degrees the sun or camera turns per frame")
    flicker.add_argument("--rpnn-samples", type=_positive_int, default=8)
    flicker.add_argument("--calibration-samples", type=_positive_int, default=16,
                         help="path tracer samples timed to find its equal-time sample count")
    flicker.add_argument("--reference-samples", type=_positive_int, default=512,
                         help="samples of the high-sample path-traced sequence")
    flicker.add_argument("--resolution", type=_positive_int, help="override the image width")
    flicker.add_argument("--threads", type=_positive_int, default=os.cpu_count() or 1)
    flicker.add_argument("--out", type=Path, default=Path("bench-out/flicker"))
    flicker.add_argument("--frames-from", type=Path, nargs="+", metavar="FOLDER",
                         help="instead: the temporal noise of each folder's EXR frames (rendered elsewhere, e.g. "
                              "by Blender's RPNN engine)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    use_kernel_cache_of_these_sources()  # before the command imports its kernels
    if hasattr(signal, "SIGXFSZ"):  # over the file size limit a write fails with EFBIG instead of killing us
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    if hasattr(sys.stderr, "reconfigure"):  # a message quoting undecodable input still prints
        sys.stderr.reconfigure(errors="backslashreplace")
    if args.command in ("render", "bench", "serve"):
        tune_for_rendering()  # before the command imports torch
    try:
        if args.command == "render":
            from .commands import render_command
            render_command(args)
        elif args.command == "serve":
            from .commands import render_command
            from .serve import serve
            serve(_parser(), render_command)
        elif args.command == "compare":
            from .commands import compare_command
            compare_command(args)
        elif args.command == "datagen":
            from .commands import datagen_command
            datagen_command(args)
        elif args.command == "train":
            from .neural.train import train_command
            train_command(args)
        elif args.command == "calibrate":
            from .neural.train import calibrate_command
            calibrate_command(args)
        elif args.command == "bench" and args.bench == "pt":
            from .bench.pt import bench_pt
            bench_pt(args)
        elif args.command == "bench" and args.bench == "chart":
            from .bench.chart import bench_chart
            bench_chart(args)
        elif args.command == "bench" and args.bench == "flicker":
            from .bench.flicker import bench_flicker
            bench_flicker(args)
        elif args.command == "bench" and args.bench == "rpnn":
            from .bench.rpnn import bench_rpnn
            bench_rpnn(args)
    except RpnnError as exc:
        print(f"rpnn: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        message = full_disk_message(exc)
        if message is None:
            raise
        print(f"rpnn: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rpnn: cancelled; no output written", file=sys.stderr)
        return 130
    return 0


def run() -> None:
    """The `rpnn` executable: main(), and after a cancel an exit without the interpreter's
    shutdown (torch's and numba's finalizers take about a second), so a cancelled render
    ends promptly; every output's cleanup has run by then."""
    code = main()
    if code == 130:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    run()
