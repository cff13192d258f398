"""The work behind each `rpnn` subcommand (kept apart from argument parsing)."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .atomic import atomic_outputs, check_outputs, write_errors
from .errors import RpnnError
from .process import set_threads
from .progress import progress_reporter

if TYPE_CHECKING:
    from .scene.format import SceneFile


def _model_files(path: Path) -> dict[str, Path]:
    return {"the model file": path, "the model description": path.with_suffix(".json")}


def _non_finite_pixels(image: np.ndarray) -> int:
    """How many pixels of an (H, W, C) image hold a NaN or infinite channel."""
    return int(np.count_nonzero(~np.isfinite(image).all(axis=-1)))


def _check_finite(image: np.ndarray, cause: str) -> None:
    """Refuse an image holding NaN or infinite pixels, naming their likely `cause`."""
    pixels = _non_finite_pixels(image)
    if pixels:
        raise RpnnError(f"the render has {pixels} non-finite pixel{'s' * (pixels != 1)} (NaN or infinite); no output "
                        f"written", cause)


def _overflow_cause(scene_file: SceneFile, method: str) -> str:
    suns = max((float(np.max(sun.irradiance)) for sun in scene_file.suns), default=0.0)
    sky = float(np.max(scene_file.sky_radiance))
    scene = (f"the scene's light is too bright for float32 pixels (at most 3.4e38): the largest sun irradiance is "
             f"{suns:.3g}, the sky radiance {sky:.3g}; scale the lights down (and the exposure up)")
    return scene + ("; or the model predicts non-finite radiance: retrain it or render with --method path_trace"
                    if method == "rpnn" else "")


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
    outputs = {"-o": args.output, "--preview": args.preview}
    inputs = {"the scene file": args.scene,
              **{f"the VDB of volumes[{i}]": spec.vdb for i, spec in enumerate(scene_file.volumes)},
              "the sky map": scene_file.sky_map,
              **(_model_files(args.model) if method in ("rpnn", "auto") and args.model is not None else {})}
    check_outputs(outputs, inputs)
    set_threads(args.threads)
    started = time.perf_counter()
    paths = [path for path in outputs.values() if path is not None]
    auto = None
    with atomic_outputs(paths) as temps:
        scene = build_render_scene(scene_file, max_memory_gib=args.max_memory, method=method)
        requested_bounces = args.explicit_bounces
        if method == "auto":
            auto = _choose_method(args, scene_file, scene, samples, max_bounces)
            method, samples = auto.chosen.method, auto.chosen.samples
            if method == "rpnn":
                requested_bounces = auto.chosen.explicit_bounces
        if method == "rpnn":
            from .neural.catalogue import load_for_scene
            from .neural.plan import explicit_bounces_for
            from .neural.renderer import fallback_warnings, render_rpnn

            model, model_path, warnings = load_for_scene(args.model, scene_file, scene)
            check_outputs(outputs, _model_files(model_path))
            bounces = (explicit_bounces_for(samples, model.network.config.conditioned) if requested_bounces == "auto"
                       else requested_bounces)
            print(f"rpnn: model {model_path.name} ({model.descriptor.levels} levels, "
                  f"width {model.network.config.width}), {bounces} explicit bounce{'s' * (bounces != 1)}"
                  f"{' (auto)' if args.explicit_bounces == 'auto' else ''}", file=sys.stderr, flush=True)
            for warning in warnings:
                print(f"rpnn: warning: {warning}", file=sys.stderr, flush=True)
            with progress_reporter(args.progress, "RPNN", samples, "spp") as progress:
                result = render_rpnn(scene, model, samples, seed, progress, fallback_paths=args.fallback_paths,
                                     direct_samples=args.direct_samples, explicit_bounces=bounces)
            if model.distribution is None:
                print(f"rpnn: warning: {model_path.name} has no descriptor distribution, so no sample can fall "
                      "back to path tracing; add one with `rpnn calibrate`", file=sys.stderr, flush=True)
            elif args.fallback_paths > 0:
                print(f"rpnn: fallback: {result.fallback_fraction:.2%} of the samples that hit the cloud were "
                      "outside the model's training distribution and path-traced (EXR channel 'fallback')",
                      file=sys.stderr, flush=True)
                for warning in fallback_warnings(result):
                    print(f"rpnn: warning: {warning}", file=sys.stderr, flush=True)
        else:
            with progress_reporter(args.progress, "path tracing", samples, "spp") as progress:
                result = render_path_traced(scene, samples, seed, max_bounces, progress)
        _check_finite(result.rgba, _overflow_cause(scene_file, method))
        rgba, denoised = result.rgba, {}
        if args.denoise == "oidn":
            from .denoise import denoise_scene_render

            rgba, denoised = denoise_scene_render(result.rgba, scene_file)
        with write_errors(paths):
            write_exr(temps[0], rgba, result.extra_channels(),
                      {"rpnn_denoise": json.dumps(denoised or {"denoiser": "off"}),
                       **({"rpnn_auto": json.dumps(auto.record())} if auto is not None else {})}, atomic=False)
            if args.preview is not None:
                write_png(temps[1], to_srgb8(rgba[..., :3]), atomic=False)
    print(json.dumps({"output": str(args.output), "method": method, "samples": samples,
                      "render_seconds": round(result.seconds, 3),
                      "total_seconds": round(time.perf_counter() - started, 3),
                      "paths_per_second": round(result.paths / max(result.seconds, 1e-9)),
                      **({"explicit_bounces": bounces} if method == "rpnn" else {}),
                      **({"auto": auto.record()} if auto is not None else {}),
                      "denoise": denoised or {"denoiser": "off"},
                      **({"fallback_fraction": round(result.fallback_fraction, 6)} if result.fallback is not None
                         else {})}))


def _choose_method(args: argparse.Namespace, scene_file: SceneFile, scene, samples: int, max_bounces: int):
    """Auto's choice for this render, reported on stderr (and as a JSON line with --progress lines)."""
    from .auto import choose

    print("rpnn: auto: a pilot estimates each method's cost and noise", file=sys.stderr, flush=True)
    choice = choose(scene_file, scene, samples, max_bounces, args.model, args.explicit_bounces, args.direct_samples,
                    args.fallback_paths)
    print(f"rpnn: auto: {choice.reason}", file=sys.stderr, flush=True)
    if args.progress == "lines":
        print(json.dumps({"progress": 0.0, "stage": "auto", "event": "auto", **choice.record()}), file=sys.stderr,
              flush=True)
    return choice


def _read_finite_exr(path: Path, role: str) -> np.ndarray:
    from .image_io import read_exr

    image = read_exr(path)
    pixels = _non_finite_pixels(image)
    if pixels:
        raise RpnnError(f"the {role} image '{path}' has {pixels} non-finite pixel{'s' * (pixels != 1)} (NaN or "
                        "infinite), so no error metric is defined", "compare finite renders")
    return image


def compare_command(args: argparse.Namespace) -> None:
    from .compare import compare_images, difference_image
    from .image_io import write_exr

    check_outputs({"--diff": args.diff}, {"the test image": args.test, "the reference image": args.reference})
    test = _read_finite_exr(args.test, "test")
    reference = _read_finite_exr(args.reference, "reference")
    if test.shape != reference.shape:
        raise RpnnError(f"'{args.test}' is {test.shape[1]}x{test.shape[0]} but '{args.reference}' is "
                        f"{reference.shape[1]}x{reference.shape[0]}", "compare renders of the same resolution")
    metrics = compare_images(test, reference)
    undefined = [name for name, value in metrics.as_dict().items() if not math.isfinite(value)]
    if undefined:
        raise RpnnError(f"{', '.join(undefined)} of '{args.test}' against '{args.reference}' came out NaN or "
                        "infinite", "compare renders of moderate values (scale both images down)")
    if args.diff is not None:
        write_exr(args.diff, difference_image(test, reference))
    if args.json:
        print(json.dumps(metrics.as_dict()))
    else:
        for name, value in metrics.as_dict().items():
            print(f"{name:>10}: {value:.6g}")
    sys.stdout.flush()


def datagen_command(args: argparse.Namespace) -> None:
    from .neural.datagen import MIN_ABSORPTION, DatagenConfig, generate

    if args.jobs is not None and args.ray is not None:
        raise RpnnError(f"--jobs {args.jobs} and --ray {args.ray} together: Ray runs one shard per cluster CPU "
                        "itself", "drop --jobs to use the Ray cluster, or --ray to use local worker processes")
    set_threads(args.threads)
    low, high = args.cloud_size_mfp
    if low > high:
        raise RpnnError(f"--cloud-size-mfp {low:g} {high:g}: the low end is above the high end", "swap them")
    if args.min_albedo is not None and not args.min_albedo < 1.0 - MIN_ABSORPTION:
        raise RpnnError(f"--min-albedo {args.min_albedo:g} is not below {1.0 - MIN_ABSORPTION:g}", "use e.g. 0.8")
    g_low, g_high = args.phase_g
    if not 0.0 <= g_low <= g_high < 1.0:
        raise RpnnError(f"--phase-g {g_low:g} {g_high:g} is not a range within [0, 1)", "use e.g. 0 0.95")
    config = DatagenConfig(points_per_shard=args.points_per_shard, paths_per_point=args.paths_per_point,
                           resolution=args.resolution, relative_ci=args.relative_ci, cloud_size_mfp=(low, high),
                           max_bounces=args.max_bounces, min_albedo=args.min_albedo,
                           phase_g_range=(g_low, g_high))
    try:
        with progress_reporter("bar", f"datagen {args.split}", args.shards, "shard") as progress:
            if args.ray is None:
                written = generate(args.out, args.split, args.shards, config, progress, jobs=args.jobs or 1)
            else:
                from .cluster.ray_datagen import generate_on_ray

                written = generate_on_ray(args.out, args.split, args.shards, config, args.ray, progress)
    except ValueError as exc:
        raise RpnnError(str(exc), "choose an empty output folder for new settings") from exc
    print(json.dumps({"out": str(args.out), "split": args.split, "shards": args.shards, "written": written}))
