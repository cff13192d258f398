"""`rpnn bench chart`: error against time for every method on the benchmark scenes.

Per scene (default: samples/bench/*.json, rpnn.bench.scenes): a cached converged
reference, then ladders of our path tracer, Cycles and the RPNN with every model (the
renderer's `auto` explicit bounces per rung), the denoised rungs: Cycles + OpenImageDenoise (adaptive
sampling off and on), our path tracer + OIDN and the default RPNN + OIDN
(docs/denoise.md), and Auto (rpnn.auto; requests along the path tracer's ladder, its
pilot timed with it). Per metric the default model's converged error, the speed-ups at
equal error and the time ratios against every baseline; Auto's time over the fastest
other method's at Auto's FLIP (`--resummarize` recomputes them from OUT/chart.csv).
`--resolutions` renders several widths; `--optical-depth-sweep`
adds one validation cloud at albedo 1.0 and density x1, x5, x20 with a bounce limit of
SWEEP_MAX_BOUNCES, whose bias the summary bounds. Writes chart.csv, chart.json, chart.md
and PNGs; docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from ..auto import AutoChoice, choose
from ..process import set_threads
from ..compare import hdr_flip, relmse
from ..cycles.fine_grid import CYCLES_VOXEL_THICKNESS, refined_for_cycles
from ..cycles.runner import render_with_cycles
from ..denoise import denoise_for_scene
from ..errors import RpnnError
from ..image_io import read_exr, to_srgb8, write_exr, write_png
from ..neural.model_io import load_model
from ..render import render_path_traced
from ..neural.catalogue import MODELS, select_model
from ..neural.domain import check_domain, cloud_size_mfp
from ..neural.renderer import render_rpnn
from ..neural.plan import explicit_bounces_for
from ..scene.build import RenderScene, build_render_scene
from ..scene.format import SceneFile, load_scene_file
from ..volume.vdb import read_float_grid
from .common import cached_reference, converged_rung, error_without_reference_noise, reference_noise, scene_copy
from .rpnn import validation_scene

BUNDLED = Path(__file__).resolve().parents[3] / "samples" / "bench"
REFERENCE_SEED = 10_000
LADDER_SEED = 1
SWEEP_FACTORS = (1, 5, 20)
SWEEP_SIZE_MFP = 50.0  # the x1 cloud's extent in mean free paths (the training sizes)
# Albedo 1.0 ends paths only where they leave the cloud; at x20 (1000 mean free paths) a
# few diffuse for thousands of scatterings, so the limit is far above that.
SWEEP_MAX_BOUNCES = 100_000
CYCLES_MAX_BOUNCES = 1024  # Cycles' hard maximum of volume_bounces: it truncates the sweep's paths there
FRAME_PIXELS = 1920 * 1080
CYCLES_VARIANTS = {"Cycles": {}, "Cycles + OIDN": {"denoise": True},
                   "Cycles + OIDN, adaptive": {"denoise": True, "adaptive": True}}
AUTO_LABELS = ("Auto", "Auto + OIDN")
AUTO_TOLERANCE = 1.2  # the target: Auto at most this much slower than the best method at equal FLIP
# The artist baseline: every method's time to the FLIP of Cycles + OIDN at this many spp.
ARTIST_BASELINE = ("Cycles + OIDN", 16)


def _ladder(text: str, option: str) -> list[int]:
    try:
        ladder = sorted({int(v) for v in text.split(",")})
    except ValueError as exc:
        raise RpnnError(f"{option} '{text}' is not a list of sample counts", f"e.g. {option} 1,2,4,8") from exc
    if len(ladder) < 2 or ladder[0] < 1:
        raise RpnnError(f"{option} needs at least two positive sample counts", f"e.g. {option} 1,2,4,8")
    return ladder


def denoised(rgba: np.ndarray, scene_file: SceneFile) -> tuple[np.ndarray, float]:
    """A ladder image denoised as `rpnn render --denoise oidn` does, and the seconds it took."""
    started = time.perf_counter()
    image = denoise_for_scene(rgba, scene_file)
    return image, time.perf_counter() - started


def sweep_scenes(folder: Path, width: int) -> list[Path]:
    """Scene files of validation cloud 0 at albedo 1.0 and density x SWEEP_FACTORS, with
    the sweep's bounce limit."""
    paths = []
    for factor in SWEEP_FACTORS:
        data = validation_scene(0, folder, width, SWEEP_SIZE_MFP * factor, 64)
        data["volumes"][0].update(albedo=[1.0] * 3, name=f"validation 0, albedo 1.0, density x{factor}")
        data["render"]["max_bounces"] = SWEEP_MAX_BOUNCES
        path = folder / f"sweep_x{factor}.json"
        path.write_text(json.dumps(data))
        paths.append(path)
    return paths


def truncation_bias(scene_file: SceneFile, samples: int, limit: int) -> float:
    """The relative mean radiance a bounce limit of `limit` loses against the scene's own
    limit: the relative difference of same-seed renders (each path's random numbers do not
    depend on the limit, so the difference is what paths cut at `limit` would carry)."""
    scene = build_render_scene(scene_file)
    full = render_path_traced(scene, samples, REFERENCE_SEED, scene_file.render.max_bounces).rgba[..., :3].mean()
    short = render_path_traced(scene, samples, REFERENCE_SEED, limit).rgba[..., :3].mean()
    return float((full - short) / max(full, 1e-12))


def grid_digest(path: Path, grid_name: str) -> str:
    """A hash of a VDB grid's voxels, placement and transform: what the image depends on.
    Not the file's bytes: OpenVDB writes a fresh UUID into every file, so a grid written
    again (the sweep's, each run) would never find its kept reference."""
    grid = read_float_grid(path, grid_name)
    digest = hashlib.sha256(np.ascontiguousarray(grid.values, dtype=np.float32).tobytes())
    digest.update(np.asarray(grid.index_min, dtype=np.int64).tobytes())
    digest.update(np.asarray(grid.index_to_file, dtype=np.float64).tobytes())
    return digest.hexdigest()


def _reference(scene_file: SceneFile, samples: int, out: Path, name: str) -> tuple[np.ndarray, float | None]:
    """The converged reference, kept in OUT and reused (or continued to more samples)
    while the scene, its VDB contents and the bounce limit stay the same."""
    data = json.loads(scene_file.path.read_text())
    data.pop("render", None)
    for volume in data["volumes"]:  # the grid's contents, not where this checkout keeps it
        volume["vdb"] = grid_digest(Path(volume["vdb"]), volume.get("grid", "density"))
    max_bounces = scene_file.render.max_bounces
    return cached_reference(
        [data, REFERENCE_SEED, max_bounces], samples,
        lambda spp, previous: render_path_traced(build_render_scene(scene_file), spp, REFERENCE_SEED, max_bounces,
                                                 previous=previous),
        out, name)


def _plot(rows: list[dict], scene: str, title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), dpi=100)
    labels = list(dict.fromkeys(r["label"] for r in rows if r["scene"] == scene))
    for ax, metric, name in ((axes[0], "relmse", "relMSE"), (axes[1], "flip", "mean HDR-FLIP")):
        for label in labels:
            series = [r for r in rows if r["scene"] == scene and r["label"] == label]
            style = "--" if "no fallback" in label else "-"
            ax.loglog([r["seconds"] for r in series], [r[metric] for r in series], style, marker="o",
                      markersize=3, label=label)
        ax.set_xlabel("seconds (2 CPU threads)")
        ax.set_ylabel(f"{name} vs converged reference")
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(title, fontsize=9)
    _save_with_legend(fig, axes[0], path)


def _plot_overview(rows: list[dict], scenes: list[str], path: Path) -> None:
    """relMSE against seconds for every scene in one figure (the README's chart)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = min(3, len(scenes))
    lines = -(-len(scenes) // columns)
    fig, axes = plt.subplots(lines, columns, figsize=(4.2 * columns, 3.4 * lines), dpi=100, squeeze=False)
    for ax, scene in zip(axes.flat, scenes):
        labels = list(dict.fromkeys(r["label"] for r in rows if r["scene"] == scene))
        for label in labels:
            series = [r for r in rows if r["scene"] == scene and r["label"] == label]
            ax.loglog([r["seconds"] for r in series], [r["relmse"] for r in series],
                      "--" if "no fallback" in label else "-", marker="o", markersize=2, label=label)
        ax.set_title(scene, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.set_xlabel("seconds", fontsize=8)
        ax.set_ylabel("relMSE", fontsize=8)
    for ax in list(axes.flat)[len(scenes):]:
        ax.axis("off")
    _save_with_legend(fig, axes.flat[0], path)


def _save_with_legend(fig, ax, path: Path) -> None:
    """The figure with `ax`'s legend right of the plots, where it hides no curve; the
    saved box grows to hold it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=7, frameon=False)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def _speedup(rpnn_row: dict, rows: list[dict], metric: str) -> dict:
    """The other method's time for the RPNN's error over the RPNN's time.

    Within the other method's ladder: log-log interpolation ("interpolated"). Below
    its lowest error, relMSE is extrapolated from the last rung with relMSE x time
    constant (an unbiased renderer's law; the most favourable assumption for the
    other method) when its last segment still falls like Monte Carlo noise (log-log
    slope steeper than -0.5) ("extrapolated"), else not at all ("not reached"); FLIP
    has no such law, so there the ladder's longest time gives a lower bound ("at
    least")."""
    times = np.array([r["seconds"] for r in rows])
    errors = np.array([r[metric] for r in rows])
    target = rpnn_row[metric]
    if target >= errors.min():
        return {"value": _first_time_at(target, rows, metric) / rpnn_row["seconds"], "kind": "interpolated"}
    if metric == "flip":
        return {"value": float(times.max()) / rpnn_row["seconds"], "kind": "at least"}
    slope = math.log(errors[-1] / errors[-2]) / math.log(times[-1] / times[-2])
    if slope > -0.5:
        return {"value": None, "kind": "not reached"}
    seconds = float(errors[-1] * times[-1] / target)  # relMSE x time constant from the last rung
    return {"value": seconds / rpnn_row["seconds"], "kind": "extrapolated"}


def _first_time_at(target: float, ladder: list[dict], metric: str) -> float:
    """When a ladder (its rows) first reaches `target` in `metric`, at least its lowest error:
    log-log interpolation into the first rung at or below it. A denoised ladder's error
    need not fall monotonically, so this takes the first crossing rather than sorting by
    error. Above the first rung's error: extrapolated back along a falling first segment,
    but to no less than one sample's share of the first rung's time (no render takes fewer
    than one sample; a flat first segment would extrapolate to almost nothing)."""
    ladder = sorted(ladder, key=lambda r: r["seconds"])
    times = np.array([r["seconds"] for r in ladder])
    errors = np.array([r[metric] for r in ladder])
    i = int(np.argmax(errors <= target))
    if i == 0:
        if len(errors) < 2 or errors[1] >= errors[0]:
            return float(times[0])
        i = 1
    slope = math.log(times[i] / times[i - 1]) / math.log(errors[i] / errors[i - 1])
    seconds = float(times[i - 1] * math.exp(slope * math.log(target / errors[i - 1])))
    if target <= errors[0]:
        return seconds
    first_samples = ladder[0].get("chosen_samples") or ladder[0]["spp"]  # Auto's: what its choice rendered
    return max(seconds, float(times[0] / first_samples))


def bench_chart(args: argparse.Namespace) -> None:
    if args.resummarize:
        resummarize(args.out)
        return
    set_threads(args.threads)
    scenes = [Path(p) for p in args.scenes] if args.scenes is not None else sorted(BUNDLED.glob("*.json"))
    if not scenes and not args.optical_depth_sweep:
        raise RpnnError(f"no benchmark scenes in '{BUNDLED}'", "pass --scenes, or run samples/make_samples.py")
    if args.resolution is not None and args.resolutions is not None:
        raise RpnnError("--resolution and --resolutions were both given", "use --resolutions alone, e.g. 128,512")
    widths = [args.resolution] if args.resolutions is None else _widths(args.resolutions)
    pt_ladder = _ladder(args.pt_ladder, "--pt-ladder")
    cycles_ladder = _ladder(args.cycles_ladder, "--cycles-ladder")
    rpnn_ladder = _ladder(args.rpnn_ladder, "--rpnn-ladder")
    model_paths = [Path(p) for p in (args.models or sorted(MODELS.glob("rpnn-*.safetensors")))]
    models = {p.stem: load_model(p) for p in model_paths}
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    summary: dict = {"threads": args.threads, "reference_samples": args.reference_samples, "scenes": []}
    with tempfile.TemporaryDirectory() as tmp:
        runs = [(path, width) for width in widths for path in scenes]
        if args.optical_depth_sweep:
            sweep = Path(tmp) / "sweep"
            sweep.mkdir()
            runs += [(path, width) for width in widths for path in sweep_scenes(sweep, width or 128)]
        for scene_path, width in runs:
            name = scene_path.stem if len(widths) == 1 else f"{scene_path.stem}@{width}"
            scene_file = load_scene_file(scene_copy(scene_path, width, Path(tmp), f"{name}.json"))
            scene = build_render_scene(scene_file)
            max_bounces = scene_file.render.max_bounces
            title = f"{name}: {scene_file.volumes[0].name.split(': ', 1)[-1]} ({scene_file.camera.width}x" \
                    f"{scene_file.camera.height})"
            print(title, flush=True)
            render_path_traced(scene, 1, 0, max_bounces)  # compile and warm up
            reference, reference_seconds = _reference(scene_file, args.reference_samples, out, name)

            def record(label: str, method: str, spp: int, seconds: float, image: np.ndarray, **extra) -> None:
                row = dict(scene=name, label=label, method=method, spp=spp, seconds=seconds,
                           relmse=relmse(image, reference), flip=hdr_flip(image, reference), **extra)
                rows.append(row)
                print(f"  {label:<34} {spp:5d} spp {seconds:8.2f} s  relMSE {row['relmse']:.4g}  "
                      f"FLIP {row['flip']:.4f}", flush=True)

            for spp in pt_ladder:
                result = render_path_traced(scene, spp, LADDER_SEED, max_bounces)
                record("path tracer", "path_trace", spp, result.seconds, result.rgba)
                image, seconds = denoised(result.rgba, scene_file)
                record("path tracer + OIDN", "path_trace", spp, result.seconds + seconds, image)
            cycles_grids = None
            if not args.no_cycles:
                cycles_grids = refined_for_cycles(scene_file, Path(tmp) / f"{name}_cycles",
                                                  args.cycles_voxel_thickness or CYCLES_VOXEL_THICKNESS)
                print(f"  Cycles: grids refined {', '.join(f'{2 ** n}x' for n in cycles_grids.refinements)}, densest "
                      f"voxel {', '.join(f'{t:.3g}' for t in cycles_grids.thickness)} mean free paths", flush=True)
                for warning in cycles_grids.warnings:
                    print(f"  warning: {warning}", flush=True)
            for label, variant in CYCLES_VARIANTS.items():
                for spp in [] if cycles_grids is None else cycles_ladder:
                    seconds, image = cycles_rung(cycles_grids.scene, Path(tmp) / f"{name}_cycles.exr", spp,
                                                 args.threads, **variant)
                    record(label, "cycles", spp, seconds, image)
            default = select_model(cloud_size_mfp(scene)).stem if args.models is None else model_paths[0].stem
            series = [(f"RPNN {stem}", stem, 4) for stem in models]
            series.append(("RPNN default, no fallback", default, 0))
            try:
                warnings = check_domain(models[default], scene_file, scene)
            except RpnnError as exc:  # e.g. the sweep's densest cloud: outside every model's training
                warnings, series = [f"no RPNN rungs: {exc}"], []
                print(f"  {warnings[0]}", flush=True)
            for label, stem, fallback_paths in series:
                model = models[stem]
                check_domain(model, scene_file, scene)
                render_rpnn(scene, model, 1, 0, fallback_paths=fallback_paths, explicit_bounces=1)  # warm up
                for spp in rpnn_ladder:
                    result = render_rpnn(scene, model, spp, LADDER_SEED, fallback_paths=fallback_paths,
                                         explicit_bounces=explicit_bounces_for(spp, model.network.config.conditioned))
                    record(label, "rpnn", spp, result.seconds, result.rgba, model=stem,
                           fallback_fraction=result.fallback_fraction)
                    if stem == default and fallback_paths:
                        image, seconds = denoised(result.rgba, scene_file)
                        record("RPNN default + OIDN", "rpnn", spp, result.seconds + seconds, image, model=stem,
                               fallback_fraction=result.fallback_fraction)
                if stem == default and fallback_paths:
                    write_png(out / f"{name}_rpnn.png", to_srgb8(result.rgba[..., :3]))
                    write_exr(out / f"{name}_rpnn.exr", result.rgba, {"fallback": result.fallback})
            choose(scene_file, scene, pt_ladder[0], max_bounces)  # warm up: the pilot's kernels and model load
            for spp in pt_ladder:
                seconds, image, choice = auto_rung(scene_file, scene, spp, max_bounces, models)
                chosen = {"chosen": choice.chosen.method if choice.chosen.model is None
                          else f"rpnn {choice.chosen.model.stem}", "chosen_samples": choice.chosen.samples}
                record("Auto", "auto", spp, seconds, image, **chosen)
                image, denoise_seconds = denoised(image, scene_file)
                record("Auto + OIDN", "auto", spp, seconds + denoise_seconds, image, **chosen)
            _plot(rows, name, title, out / f"{name}.png")
            facts = {"title": title, "warnings": warnings, "reference_seconds": reference_seconds,
                     "pixels": scene_file.camera.width * scene_file.camera.height, "max_bounces": max_bounces}
            if cycles_grids is not None:
                facts["cycles_grid_refinement"] = [2 ** n for n in cycles_grids.refinements]
                facts["cycles_voxel_thickness"] = cycles_grids.thickness
                facts["warnings"] = warnings + cycles_grids.warnings
            if scene_path.stem.startswith("sweep_"):
                spp = min(64, args.reference_samples)
                # Paths cut at N / 10 carry more than those cut at N: a bound on the reference's bias.
                facts["truncation_bias_bound"] = truncation_bias(scene_file, spp, max_bounces // 10)
                facts["cycles_truncation_bias"] = truncation_bias(scene_file, spp, CYCLES_MAX_BOUNCES)
            summary["scenes"].append(scene_entry(rows, name, default, args.reference_samples, facts))
    write_results(out, rows, summary)


def auto_rung(scene_file: SceneFile, scene: RenderScene, spp: int, max_bounces: int,
              models: dict) -> tuple[float, np.ndarray, AutoChoice]:
    """One Auto rung, requesting the path tracer's noise at `spp`: its seconds (the pilot's
    and the chosen render's), image and choice."""
    started = time.perf_counter()
    choice = choose(scene_file, scene, spp, max_bounces)
    pilot_seconds = time.perf_counter() - started
    chosen = choice.chosen
    if chosen.method == "rpnn":
        model = models.get(chosen.model.stem) or load_model(chosen.model)
        result = render_rpnn(scene, model, chosen.samples, LADDER_SEED, explicit_bounces=chosen.explicit_bounces)
    else:
        result = render_path_traced(scene, chosen.samples, LADDER_SEED, max_bounces)
    return pilot_seconds + result.seconds, result.rgba, choice


def auto_against_best(rows: list[dict], scene: str) -> dict:
    """Per Auto rung of `scene`: the fastest other method's time to reach Auto's FLIP (along
    its ladder, as `_first_time_at`; a method whose ladder never gets there is slower than
    its longest run and is left out) and Auto's time over it; the worst ratio and whether it
    is within AUTO_TOLERANCE (Auto + OIDN likewise)."""
    others: dict[str, list[dict]] = {}
    for r in rows:
        if r["scene"] == scene and r["label"] not in AUTO_LABELS:
            others.setdefault(r["label"], []).append(r)
    result = {}
    for label in AUTO_LABELS:
        rungs = []
        for r in (r for r in rows if r["scene"] == scene and r["label"] == label):
            best, best_seconds = None, math.inf
            for other, series in others.items():
                flips = np.array([x["flip"] for x in series])
                if len(series) < 2 or flips.min() > r["flip"]:
                    continue
                seconds = _first_time_at(r["flip"], series, "flip")
                if seconds < best_seconds:
                    best, best_seconds = other, seconds
            rungs.append({"spp": r["spp"], "chosen": r.get("chosen"), "chosen_samples": r.get("chosen_samples"),
                          "seconds": r["seconds"], "flip": r["flip"], "best": best,
                          "best_seconds": None if best is None else best_seconds,
                          "ratio": None if best is None else r["seconds"] / best_seconds})
        if rungs:
            ratios = [g["ratio"] for g in rungs if g["ratio"] is not None]
            worst = max(ratios, default=None)
            result[label] = {"rungs": rungs, "worst_ratio": worst,
                             "within_tolerance": worst is None or worst <= AUTO_TOLERANCE}
    return result


def at_artist_baseline(rows: list[dict], scene: str) -> dict | None:
    """The FLIP of ARTIST_BASELINE on `scene`, and per other method its time to reach it
    (first crossing along its ladder; None where its ladder never does) and the baseline's
    time over it (the issue's target: >= 5 for the RPNN at 512^2, >= 300 mean free paths)."""
    label, spp = ARTIST_BASELINE
    base = next((r for r in rows if r["scene"] == scene and r["label"] == label and r["spp"] == spp), None)
    if base is None:
        return None
    methods: dict[str, list[dict]] = {}
    for r in rows:
        if r["scene"] == scene and r["label"] != label:
            methods.setdefault(r["label"], []).append(r)
    reached = {}
    for other, series in methods.items():
        flips = np.array([x["flip"] for x in series])
        seconds = None if len(series) < 2 or flips.min() > base["flip"] else \
            _first_time_at(base["flip"], series, "flip")
        reached[other] = {"seconds": seconds, "speedup": None if seconds is None else base["seconds"] / seconds}
    return {"baseline": f"{label} {spp} spp", "flip": base["flip"], "seconds": base["seconds"], "methods": reached}


def cycles_rung(scene_file: SceneFile, exr: Path, spp: int, threads: int, denoise: bool = False,
                adaptive: bool = False) -> tuple[float, np.ndarray]:
    """One Cycles ladder rung (raw, or with the artist settings): its seconds and image."""
    run = render_with_cycles(scene_file, exr, spp, scene_file.render.max_bounces, threads, seed=LADDER_SEED,
                             denoise=denoise, adaptive=adaptive)
    return run.seconds, read_exr(exr)


def _widths(text: str) -> list[int]:
    try:
        widths = sorted({int(v) for v in text.split(",")})
    except ValueError:
        widths = []
    if not widths or widths[0] < 1:
        raise RpnnError(f"--resolutions '{text}' is not a list of image widths", "e.g. --resolutions 128,512")
    return widths


def write_results(out: Path, rows: list[dict], summary: dict) -> None:
    with open(out / "chart.csv", "w", newline="") as f:
        fields = list(dict.fromkeys(k for r in rows for k in r))
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    (out / "chart.json").write_text(json.dumps(summary, indent=2) + "\n")
    _plot_overview(rows, [s["scene"] for s in summary["scenes"]], out / "chart.png")
    table = summary_table(summary)
    (out / "chart.md").write_text(table)
    print("\n" + table, flush=True)


def resummarize(out: Path) -> None:
    """Recompute chart.json, chart.md and chart.png from OUT/chart.csv and the scene
    facts in OUT/chart.json (no rendering)."""
    try:
        with open(out / "chart.csv", newline="") as f:
            rows = [{k: (float(v) if k in ("seconds", "relmse", "flip", "fallback_fraction") and v != "" else
                         int(v) if k == "spp" or (k == "chosen_samples" and v != "") else v)
                     for k, v in r.items()} for r in csv.DictReader(f)]
        summary = json.loads((out / "chart.json").read_text())
    except FileNotFoundError as exc:
        raise RpnnError(f"{exc.filename} is missing", "run rpnn bench chart into that folder first") from exc
    keep = ("title", "warnings", "reference_seconds", "pixels", "max_bounces", "truncation_bias_bound",
            "cycles_truncation_bias", "cycles_grid_refinement", "cycles_voxel_thickness")
    summary["scenes"] = [scene_entry(rows, s["scene"], s["default_model"], summary["reference_samples"],
                                     {k: s[k] for k in keep if k in s}) for s in summary["scenes"]]
    write_results(out, rows, summary)


def scene_entry(rows: list[dict], scene: str, default: str, reference_samples: int, facts: dict) -> dict:
    """One scene's summary: per metric the default RPNN's converged error, the samples
    and time it took, and the path tracer's and Cycles' time for that error over it;
    relMSE against the noise-free image (the reference's noise removed from every
    method's error, as in `rpnn bench rpnn`), with the figures as measured beside it."""
    noise = reference_noise([r for r in rows if r["scene"] == scene and r["label"] == "path tracer"][-2:],
                            reference_samples)

    def series(label: str) -> list[dict]:
        return [dict(r, relmse_without_reference_noise=error_without_reference_noise(r["relmse"], noise)[0])
                for r in rows if r["scene"] == scene and r["label"] == label]

    pt_rows, cycles_rows, rpnn_rows = series("path tracer"), series("Cycles"), series(f"RPNN {default}")
    labels = list(dict.fromkeys(r["label"] for r in rows if r["scene"] == scene))
    entry = {"scene": scene, "default_model": default, **facts, "reference_noise_relmse": noise}
    entry["auto"] = auto_against_best(rows, scene)
    entry["at_artist_baseline"] = at_artist_baseline(rows, scene)
    entry["lowest_error"] = {label: {m: min(r[m] for r in series(label)) for m in ("relmse", "flip")}
                             for label in labels}
    baselines = [label for label in BASELINES if label in labels]
    entry["time_ratios"] = {subject: time_ratios(series(subject), {b: series(b) for b in baselines},
                                                 facts.get("pixels"))
                            for subject in (f"RPNN {default}", "RPNN default + OIDN") if subject in labels}
    if not rpnn_rows:
        return entry
    entry["fallback_fraction"] = rpnn_rows[-1]["fallback_fraction"]

    def at_equal(metric: str) -> dict:
        at = converged_rung(rpnn_rows, metric)
        return {"rpnn": at[metric], "spp": at["spp"], "seconds": at["seconds"],
                "speedup_vs_path_tracer": _speedup(at, pt_rows, metric),
                "speedup_vs_cycles": _speedup(at, cycles_rows, metric) if cycles_rows else None}

    entry["relmse"] = at_equal("relmse_without_reference_noise")
    # Below RESOLVED_FRACTION of the reference's noise the error is held there: its speed-ups are lower bounds.
    entry["relmse"]["resolved"] = error_without_reference_noise(
        next(r["relmse"] for r in rpnn_rows if r["spp"] == entry["relmse"]["spp"]), noise)[1]
    entry["relmse_as_measured"] = at_equal("relmse")
    entry["flip"] = at_equal("flip")
    return entry


BASELINES = ("path tracer", "path tracer + OIDN", *CYCLES_VARIANTS)


def time_ratios(subject: list[dict], baselines: dict[str, list[dict]], pixels: int | None) -> dict:
    """Per metric (relMSE without the reference's noise, FLIP): the subject's converged rung,
    every baseline's equal-error time over the subject's time there (as `_speedup`), and
    each one's minutes for that error per 1920x1080 frame (time x frame pixels / pixels)."""
    ratios = {}
    for metric in ("relmse_without_reference_noise", "flip"):
        at = converged_rung(subject, metric)
        entry = {"error": at[metric], "spp": at["spp"], "seconds": at["seconds"],
                 "vs": {label: _speedup(at, rows, metric) for label, rows in baselines.items() if len(rows) > 1}}
        if pixels:
            scale = FRAME_PIXELS / pixels / 60.0
            entry["frame_minutes"] = {"subject": at["seconds"] * scale, **{
                label: None if r["value"] is None else r["value"] * at["seconds"] * scale
                for label, r in entry["vs"].items()}}
        ratios[metric] = entry
    return ratios


def summary_table(summary: dict) -> str:
    """Markdown: per scene and metric the default RPNN's converged error and the
    equal-error speed-ups there; then every method's lowest error."""
    def ratio(speedup: dict | None, lower_bound: bool = False) -> str:
        if speedup is None or speedup["value"] is None:
            return "—" if speedup is None else "n/r"
        value = speedup["value"]
        text = f"{value:.0f}×" if value >= 10 else f"{value:.1f}×" if value >= 0.1 else f"{value:.1g}×"
        kind = "at least" if lower_bound and speedup["kind"] in ("interpolated", "extrapolated") else speedup["kind"]
        return {"interpolated": text, "extrapolated": "~" + text, "at least": "≥ " + text}[kind]

    def pair(m: dict, lower_bound: bool = False) -> str:
        return f"{ratio(m['speedup_vs_path_tracer'], lower_bound)} / {ratio(m['speedup_vs_cycles'], lower_bound)}"

    lines = ["| scene | RPNN model | fallback | relMSE − reference noise (spp, s) | speed-up vs PT / Cycles "
             "(as measured) | FLIP (spp, s) | speed-up vs PT / Cycles | reference noise (relMSE) |",
             "|---|---|---:|---|---|---|---|---:|"]
    for s in (s for s in summary["scenes"] if "relmse" in s):
        e, measured, f = s["relmse"], s["relmse_as_measured"], s["flip"]
        lines.append(f"| {s['scene']} | {s['default_model']} | {s['fallback_fraction']:.1%} | "
                     f"{'≤ ' if not e['resolved'] else ''}{e['rpnn']:.4f} ({e['spp']}, {e['seconds']:.1f} s) | "
                     f"{pair(e, not e['resolved'])} ({pair(measured)}) | "
                     f"{f['rpnn']:.3f} ({f['spp']}, {f['seconds']:.1f} s) | {pair(f)} | "
                     f"{s['reference_noise_relmse']:.1g} |")
    labels = list(dict.fromkeys(label for s in summary["scenes"] for label in s["lowest_error"]))
    lines += ["", "relMSE against the noise-free image: the reference's noise (estimated from the path "
              "tracer's ladder) taken off every method's error; in brackets the speed-ups at the errors as "
              "measured. Speed-ups: interpolated along the other method's ladder; ~ extrapolated from its last "
              "rung with relMSE x time constant; ≥ a lower bound (its longest run had not reached the RPNN's "
              "FLIP, or the RPNN's error is below a quarter of the reference's noise, ≤, and held there); "
              "n/r not reached (its curve had flattened).", "", "Lowest relMSE / FLIP on the ladder (as measured): the RPNN's error floor where its curve flattens; the "
              "unbiased path tracer and Cycles keep falling with time, so theirs is only where the ladder "
              "stopped.", "",
              "| method | " + " | ".join(s["scene"] for s in summary["scenes"]) + " |",
              "|---|" + "---|" * len(summary["scenes"])]
    for label in labels:
        cells = [f"{s['lowest_error'][label]['relmse']:.4f} / {s['lowest_error'][label]['flip']:.3f}"
                 if label in s["lowest_error"] else "—" for s in summary["scenes"]]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines + ratio_table(summary, ratio) + auto_table(summary) + artist_table(summary)) + "\n"


def artist_table(summary: dict) -> list[str]:
    """Markdown lines: per scene the FLIP of Cycles + OIDN at 16 spp and every method's
    speed-up to reach it (n/r: its ladder never did)."""
    scenes = [s for s in summary["scenes"] if s.get("at_artist_baseline")]
    if not scenes:
        return []
    label, spp = ARTIST_BASELINE
    lines = ["", f"At the FLIP of {label} at {spp} spp: its time over each method's time to reach that FLIP:", "",
             "| scene | baseline FLIP (s) | speed-ups |", "|---|---|---|"]
    for s in scenes:
        a = s["at_artist_baseline"]
        cells = ", ".join(f"{m} " + ("n/r" if v["speedup"] is None else f"{v['speedup']:.2g}x")
                          for m, v in a["methods"].items())
        lines.append(f"| {s['scene']} | {a['flip']:.4f} ({a['seconds']:.2f} s) | {cells} |")
    return lines


def auto_table(summary: dict) -> list[str]:
    """Markdown lines: per scene Auto's choice along its requests, and its worst time over
    the fastest other method's at equal FLIP."""
    scenes = [s for s in summary["scenes"] if s.get("auto")]
    if not scenes:
        return []
    lines = ["", f"Auto (requests: the path tracer's noise at the ladder's spp) against the fastest other method at "
             f"Auto's FLIP: the worst ratio over the requests, and whether it is within {AUTO_TOLERANCE}x (the issue's "
             "target); a request no other method's ladder reaches counts as within:", "",
             "| scene | subject | choices (request spp: method, spp) | worst time / fastest other's | fastest other "
             f"there | within {AUTO_TOLERANCE}× |", "|---|---|---|---:|---|---|"]
    for s in scenes:
        for label, a in s["auto"].items():
            choices = ", ".join(f"{g['spp']}: {g['chosen']} {g['chosen_samples']}" for g in a["rungs"])
            worst = next((g for g in a["rungs"] if g["ratio"] is not None and g["ratio"] == a["worst_ratio"]), None)
            ratio, best = ("—", "—") if worst is None else (f"{worst['ratio']:.2f}", worst["best"])
            lines.append(f"| {s['scene']} | {label} | {choices} | {ratio} | {best} | "
                         f"{'yes' if a['within_tolerance'] else 'no'} |")
    return lines


def ratio_table(summary: dict, ratio) -> list[str]:
    """Markdown lines: equal-relMSE and equal-FLIP time ratios of every baseline against the
    RPNN and the RPNN + OIDN, with minutes per 1920x1080 frame; the sweep's bias bounds."""
    baselines = list(dict.fromkeys(b for s in summary["scenes"] for t in s.get("time_ratios", {}).values()
                                   for b in t["flip"]["vs"]))
    lines = ["", "Equal-error time ratios (the baseline's time for the subject's converged error over the "
             "subject's time; relMSE without the reference's noise), and minutes per 1920x1080 frame at that "
             "error (subject, then each baseline):", "",
             "| scene | subject | metric | error (spp, s) | " + " | ".join(baselines) + " | min/1080p frame |",
             "|---|---|---|---|" + "---|" * len(baselines) + "---|"]
    for s in summary["scenes"]:
        for subject, metrics in s.get("time_ratios", {}).items():
            for metric, t in metrics.items():
                minutes = t.get("frame_minutes", {})
                frame = " / ".join("—" if minutes.get(k) is None else f"{minutes[k]:.2g}"
                                   for k in ["subject", *baselines] if k in minutes)
                lines.append(f"| {s['scene']} | {subject} | {'relMSE' if metric.startswith('relmse') else 'FLIP'} "
                             f"| {t['error']:.4g} ({t['spp']}, {t['seconds']:.2f} s) | "
                             + " | ".join(ratio(t["vs"].get(b)) for b in baselines) + f" | {frame or '—'} |")
    refined = [s for s in summary["scenes"] if "cycles_grid_refinement" in s]
    if refined:
        lines += ["", "Cycles renders each scene's grids refined (the same trilinear field on smaller voxels; it "
                  "reads optically thick voxels brighter, docs/cycles-reference.md), our renderers the original:",
                  ""]
        lines += [f"- {s['scene']}: refined {', '.join(f'{n}x' for n in s['cycles_grid_refinement'])}, densest "
                  f"voxel {', '.join(f'{t:.3g}' for t in s['cycles_voxel_thickness'])} mean free paths"
                  for s in refined]
    sweep = [s for s in summary["scenes"] if "truncation_bias_bound" in s]
    if sweep:
        lines += ["", "Optical-depth sweep (albedo 1.0): the references' bounce limit and the bias it leaves "
                  "(bounded by the relative mean a limit ten times lower loses on the same seed), and the "
                  f"relative mean Cycles' own limit of {CYCLES_MAX_BOUNCES} volume bounces loses:", ""]
        lines += [f"- {s['scene']}: limit {s['max_bounces']}, bias ≤ {abs(s['truncation_bias_bound']):.2g}; "
                  f"Cycles loses {s['cycles_truncation_bias']:.2g}" for s in sweep]
    return lines
