"""The work behind each `rpnn` subcommand (kept apart from argument parsing)."""

from __future__ import annotations

import argparse
import json
import sys
import time

from .errors import RpnnError
from .process import set_threads
from .progress import progress_reporter


def render_command(args: argparse.Namespace) -> None:
    from .image_io import to_srgb8, write_exr, write_png
    from .render import render_path_traced
    from .scene.build import build_render_scene
    from .scene.format import load_scene_file

    scene_file = load_scene_file(args.scene)
    settings = scene_file.render
    method = args.method or settings.method
    samples = args.samples or settings.samples
    seed = settings.seed if args.seed is None else args.seed
    max_bounces = settings.max_bounces if args.max_bounces is None else args.max_bounces
    if max_bounces < 0:
        raise RpnnError(f"--max-bounces is {max_bounces}", "use 0 (single scattering) or more")
    for path in (args.output, args.preview):
        if path is not None and not path.parent.is_dir():
            raise RpnnError(f"output folder '{path.parent}' does not exist", "create it or choose another path")
    set_threads(args.threads)
    started = time.perf_counter()
    scene = build_render_scene(scene_file)
    if method == "rpnn":
        from .neural.catalogue import load_for_scene
        from .neural.plan import explicit_bounces_for
        from .neural.renderer import fallback_warnings, render_rpnn

        model, model_path, warnings = load_for_scene(args.model, scene_file, scene)
        bounces = explicit_bounces_for(samples) if args.explicit_bounces == "auto" else args.explicit_bounces
        print(f"rpnn: model {model_path.name} ({model.descriptor.levels} levels, "
              f"width {model.network.config.width}), {bounces} explicit bounce{'s' * (bounces != 1)}"
              f"{' (auto)' if args.explicit_bounces == 'auto' else ''}", file=sys.stderr, flush=True)
        for warning in warnings:
            print(f"rpnn: warning: {warning}", file=sys.stderr, flush=True)
        with progress_reporter(args.progress, "RPNN", samples, "spp") as progress:
            result = render_rpnn(scene, model, samples, seed, progress, fallback_paths=args.fallback_paths,
                                 direct_samples=args.direct_samples, explicit_bounces=bounces)
        if model.distribution is None:
            print(f"rpnn: warning: {model_path.name} has no descriptor distribution, so no sample can fall back "
                  "to path tracing; add one with `rpnn calibrate`", file=sys.stderr, flush=True)
        elif args.fallback_paths > 0:
            print(f"rpnn: fallback: {result.fallback_fraction:.2%} of the samples that hit the cloud were outside the "
                  "model's training distribution and path-traced (EXR channel 'fallback')", file=sys.stderr, flush=True)
            for warning in fallback_warnings(result):
                print(f"rpnn: warning: {warning}", file=sys.stderr, flush=True)
    else:
        with progress_reporter(args.progress, "path tracing", samples, "spp") as progress:
            result = render_path_traced(scene, samples, seed, max_bounces, progress)
    rgba, denoised = result.rgba, {}
    if args.denoise == "oidn":
        from .denoise import denoise_scene_render
        rgba, denoised = denoise_scene_render(result.rgba, scene_file)
    write_exr(args.output, rgba, None if result.fallback is None else {"fallback": result.fallback},
              {"rpnn_denoise": json.dumps(denoised or {"denoiser": "off"})})
    if args.preview is not None:
        write_png(args.preview, to_srgb8(rgba[..., :3]))
    print(json.dumps({"output": str(args.output), "method": method, "samples": samples, "render_seconds": round(result.seconds, 3),
                      "total_seconds": round(time.perf_counter() - started, 3),
                      "paths_per_second": round(result.paths / max(result.seconds, 1e-9)),
                      **({"explicit_bounces": bounces} if method == "rpnn" else {}),
                      "denoise": denoised or {"denoiser": "off"},
                      **({"fallback_fraction": round(result.fallback_fraction, 6)} if result.fallback is not None
                         else {})}))


def compare_command(args: argparse.Namespace) -> None:
    from .compare import compare_images, difference_image
    from .image_io import read_exr, write_exr

    test = read_exr(args.test)
    reference = read_exr(args.reference)
    if test.shape != reference.shape:
        raise RpnnError(f"'{args.test}' is {test.shape[1]}x{test.shape[0]} but '{args.reference}' is "
                        f"{reference.shape[1]}x{reference.shape[0]}", "compare renders of the same resolution")
    metrics = compare_images(test, reference)
    if args.diff is not None:
        write_exr(args.diff, difference_image(test, reference))
    if args.json:
        print(json.dumps(metrics.as_dict()))
    else:
        for name, value in metrics.as_dict().items():
            print(f"{name:>10}: {value:.6g}")
    sys.stdout.flush()


def datagen_command(args: argparse.Namespace) -> None:
    from .neural.datagen import DatagenConfig, generate

    set_threads(args.threads)
    config = DatagenConfig(points_per_shard=args.points_per_shard, paths_per_point=args.paths_per_point,
                           resolution=args.resolution, relative_ci=args.relative_ci)
    try:
        with progress_reporter("bar", f"datagen {args.split}", args.shards, "shard") as progress:
            written = generate(args.out, args.split, args.shards, config, progress)
    except ValueError as exc:
        raise RpnnError(str(exc), "choose an empty output folder for new settings") from exc
    print(json.dumps({"out": str(args.out), "split": args.split, "shards": args.shards, "written": written}))
