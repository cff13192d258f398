"""`rpnn bench rpnn`: the RPNN models against our path tracer on validation clouds.

Per cloud: a converged reference (delta tracked where the cloud covers a pixel, a forced
first scattering in its halo and edges), every model and the path tracer over ladders of
samples per pixel; relMSE and HDR-FLIP against the noise-free image, speed-ups at equal
error. Writes bench_rpnn.csv, .json and a PNG per cloud; references are kept in OUT and
reused. What each figure means: docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import tempfile
from pathlib import Path

import numpy as np

from ..process import set_threads
from ..compare import flip_exposures, hdr_flip, relmse
from ..neural.datagen import SPLIT_SEEDS
from ..errors import RpnnError
from ..image_io import to_srgb8, write_png
from ..neural.model_io import load_model
from ..render import RenderResult, render_path_traced
from ..neural.catalogue import MODELS
from ..neural.domain import check_domain
from ..neural.plan import pixels_to_force
from ..neural.renderer import render_rpnn
from ..scene.build import RenderScene, build_render_scene
from ..scene.format import parse_scene
from ..tracing.image import FORCED, SKIPPED
from ..volume.procedural import CloudShape, cumulus
from ..volume.vdb import write_float_grid
from .common import cached_reference, converged_rung, error_without_reference_noise, reference_noise

RELMSE_TARGET = 0.01
FLIP_TARGET = 0.05
BENCH_SEED_OFFSET = 500_000  # beyond every validation shard seed as well
REFERENCE_SEED = 10_000
NOISE_SEED = 20_000  # the path-traced image that adds reference-like noise (flip_noise_free)
CLOUD_ALPHA = 0.01  # reference alpha above it: the cloud's pixels; below it: its thin halo


def validation_scene(index: int, folder: Path, resolution: int, size_mfp: float, samples: int) -> dict:
    rng = np.random.default_rng(SPLIT_SEEDS["validation"] + BENCH_SEED_OFFSET + index)
    # Cumulus-like clouds that fill the frame (training shapes vary far more).
    shape = CloudShape(resolution=64, blobs=int(rng.integers(10, 20)), noise_octaves=4)
    values = cumulus(shape, seed=int(rng.integers(1 << 31)))
    vdb = folder / f"validation_{index}.vdb"
    write_float_grid(vdb, "density", values)
    h = 2.0 / shape.resolution
    matrix = (np.diag([h, h, h, 1.0]) + np.array([[0, 0, 0, -1 + 0.5 * h]] * 3 + [[0, 0, 0, 0]])).tolist()
    extinction = size_mfp / 2.0
    theta = rng.uniform(0.2, 1.2)  # sun elevation
    phi = rng.uniform(0, 2 * math.pi)
    toward_sun = [math.cos(theta) * math.cos(phi), math.cos(theta) * math.sin(phi), math.sin(theta)]
    return {
        "format": "rpnn-scene", "version": 1,
        "volumes": [{"name": f"validation {index}", "vdb": str(vdb), "index_to_world": matrix,
                     "object_to_world": matrix, "density": extinction, "space": "world",
                     "albedo": [0.99] * 3, "phase": {"type": "henyey_greenstein", "g": 0.857}}],
        "suns": [{"direction": [-c for c in toward_sun], "irradiance": [3.0] * 3, "angle": 0.0}],
        "sky": {"radiance": [0.0, 0.0, 0.0]},
        # The grid spans [-1, 1]^3; an 80 mm lens 3 units away frames the cloud inside it.
        "camera": {"projection": "perspective", "resolution": [resolution, resolution], "focal_length_mm": 80.0,
                   "camera_to_world": [[1, 0, 0, 0], [0, 0, -1, -3.0], [0, 1, 0, 0], [0, 0, 0, 1]]},
        "render": {"method": "path_trace", "samples": samples, "seed": 0, "max_bounces": 256},
    }


def converged_reference(scene: RenderScene, key: object, samples: int, seed: int, out: Path,
                        name: str) -> tuple[np.ndarray, float | None]:
    """The reference: the path tracer at `samples` spp, delta tracked where all of a
    pilot's rays collided and with a forced first scattering in the halo and edges,
    where delta tracking leaves sparse hits (docs/rpnn.md, "Forced network queries and a
    converged halo"). Kept as two cached images, the delta-tracked frame and the forced
    pixels (whose key holds those pixels); every pixel's samples are its own, so the
    combination equals one render with both estimators. The seconds are both renders',
    None when either was kept without its time."""
    halo = pixels_to_force(scene, seed)
    estimators = np.where(halo, FORCED, SKIPPED).astype(np.int8)
    delta, delta_seconds = cached_reference(
        key, samples, lambda spp, previous: render_path_traced(scene, spp, seed, 256, previous=previous),
        out, name, preview=False)
    traced = hashlib.sha256(np.packbits(halo).tobytes()).hexdigest()
    forced, forced_seconds = cached_reference(
        [key, "forced where a pilot ray missed", traced], samples,
        lambda spp, previous: render_path_traced(scene, spp, seed, 256, previous=previous, estimators=estimators),
        out, f"{name}_halo", preview=False)
    reference = np.where(halo[..., None], forced, delta)
    write_png(out / f"{name}_reference.png", to_srgb8(reference[..., :3]))
    seconds = None if delta_seconds is None or forced_seconds is None else delta_seconds + forced_seconds
    return reference, seconds


def _plot(rows: list[dict], scene: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    for label in sorted({r["label"] for r in rows if r["scene"] == scene}):
        series = [r for r in rows if r["scene"] == scene and r["label"] == label]
        ax.loglog([r["seconds"] for r in series], [r["relmse"] for r in series], marker="o", label=label)
    ax.axhline(RELMSE_TARGET, color="gray", linestyle="--", label="target relMSE")
    ax.set_xlabel("seconds")
    ax.set_ylabel("relMSE vs converged reference")
    ax.set_title(scene)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def reference_noise_flip(signal: np.ndarray, path_traced: np.ndarray, path_traced_samples: int,
                         reference: np.ndarray, reference_samples: int) -> float:
    """Estimated FLIP between the reference and the noise-free image: the path tracer's
    noise (its image minus the reference, variance s^2 (1/p + 1/R)), scaled to the
    reference's variance s^2 / R, added to a smooth image of the same cloud
    (`signal`: a converged RPNN render) and compared with it. FLIP keeps seeing Monte
    Carlo noise long after relMSE calls a reference converged; this is the part of
    every measured FLIP that no renderer can remove."""
    p, r = path_traced_samples, reference_samples
    noise = (path_traced[..., :3] - reference[..., :3]) * math.sqrt(p / (p + r))
    noisy = signal.copy()
    noisy[..., :3] = np.maximum(signal[..., :3] + noise, 0.0)
    return hdr_flip(noisy, signal)


def flip_noise_free(image: np.ndarray, reference: np.ndarray, reference_samples: int,
                    path_traced: np.ndarray, path_traced_samples: int) -> float:
    """FLIP of `image` against the reference with the reference's noise extrapolated away.

    Blends (1 - c) reference + c path_traced of an independent path-traced image have
    f = (1 - c)^2 + c^2 R / p = 1, 2, 3 times the reference's noise variance (R, p the
    sample counts); FLIP against them is fitted linearly in f and read at f = 0. An
    estimate: it removes most, not all, of the reference noise's share (docs/benchmarks.md)."""
    ratio = reference_samples / path_traced_samples
    factors = (1.0, 2.0, 3.0)
    flips = []
    for f in factors:
        c = (1.0 + math.sqrt(1.0 + (1.0 + ratio) * (f - 1.0))) / (1.0 + ratio) if f > 1.0 else 0.0
        flips.append(hdr_flip(image, (1.0 - c) * reference + c * path_traced))
    intercept = np.polyfit(factors, flips, 1)[1]
    return max(float(intercept), 0.0)


def halo_brightness(image: np.ndarray, reference: np.ndarray) -> float:
    """Summed luminance of `image` over the reference's where the reference's alpha is
    below CLOUD_ALPHA (the thin halo; pixels the cloud misses add zero to both); 1 for
    an unbiased image up to noise, nan when the reference has no light there."""
    halo = reference[..., 3] < CLOUD_ALPHA
    expected = float(reference[..., :3][halo].sum())
    return float(image[..., :3][halo].sum()) / expected if expected > 0 else math.nan


def _pt_time_for(error: float, pt_rows: list[dict], noise: float = 0.0) -> float:
    """Time for the path tracer to reach relMSE `error` against a noise-free reference,
    from (relMSE - the reference's noise) x time ~ constant (the mean of its two highest
    rungs)."""
    efficiency = np.mean([(r["relmse"] - noise) * r["seconds"] for r in pt_rows[-2:]])
    return float(efficiency / error)


def summarize(rows: list[dict], clouds: list[dict], names: list[str], explicit_bounces: int) -> dict:
    """Per model: the converged rung's errors and speed-up, the lowest FLIP per cloud,
    whether it meets the targets on every cloud; and the default model (the smallest
    that does, else the most accurate by relMSE)."""
    summary = {"relmse_target": RELMSE_TARGET, "flip_target": FLIP_TARGET, "explicit_bounces": explicit_bounces,
               "clouds": clouds, "models": []}
    for model_name in names:
        finals, speedups, measured_speedups, denoised, best_flips, best_noise_free = [], [], [], [], [], []
        best_cloud_exposures = []
        resolved = True
        for index in range(len(clouds)):
            name = f"validation_{index}"
            noise = clouds[index]["reference_noise_relmse"]
            ladder_rows = [dict(r, relmse_without_reference_noise=error_without_reference_noise(r["relmse"], noise)[0])
                           for r in rows if r["scene"] == name and r["model"] == model_name]
            # Converged: where the error against the noise-free image stops falling.
            final = converged_rung(ladder_rows, "relmse_without_reference_noise")
            best_flips.append(min(ladder_rows, key=lambda r: r["flip"]))
            best_noise_free.append(min(r["flip_noise_free"] for r in ladder_rows))
            best_cloud_exposures.append(min(r["flip_cloud_exposures"] for r in ladder_rows))
            pt_rows = [r for r in rows if r["scene"] == name and r["label"] == "path tracer"]
            finals.append(final)
            error, resolved_here = error_without_reference_noise(final["relmse"], noise)
            resolved = resolved and resolved_here
            speedups.append(_pt_time_for(error, pt_rows, noise) / final["seconds"])
            # The same errors as measured, reference noise and all: what earlier benches reported.
            measured_speedups.append(_pt_time_for(final["relmse"], pt_rows) / final["seconds"])
            denoised.append(max(final["relmse"] - noise, 0.0))
        entry = {"model": model_name, "weights": finals[0]["weights"], "spp": finals[0]["spp"],
                 "mean_relmse": float(np.mean([f["relmse"] for f in finals])),
                 "mean_relmse_without_reference_noise": float(np.mean(denoised)),
                 "mean_flip": float(np.mean([f["flip"] for f in finals])),
                 # FLIP keeps falling after relMSE has converged (it sees the remaining noise).
                 "mean_lowest_flip": float(np.mean([f["flip"] for f in best_flips])),
                 "lowest_flip_spp": best_flips[0]["spp"],
                 "lowest_flip_per_cloud": [f["flip"] for f in best_flips],
                 "lowest_flip_noise_free_per_cloud": best_noise_free,
                 "mean_lowest_flip_noise_free": float(np.mean(best_noise_free)),
                 # FLIP with the exposure range of the cloud's pixels (flip_exposures), per cloud.
                 "lowest_flip_cloud_exposures_per_cloud": best_cloud_exposures,
                 "halo_brightness_per_cloud": [f["halo_brightness"] for f in finals],
                 "mean_relmse_cloud": float(np.mean([f["relmse_cloud"] for f in finals])),
                 "mean_flip_cloud": float(np.mean([f["flip_cloud"] for f in finals])),
                 "mean_coverage": float(np.mean([f["coverage"] for f in finals])),
                 "mean_seconds": float(np.mean([f["seconds"] for f in finals])),
                 "speedup_vs_path_tracer_at_equal_error": float(np.exp(np.mean(np.log(speedups)))),
                 "speedup_per_cloud": speedups,
                 "speedup_is_lower_bound": not resolved,
                 "speedup_at_equal_measured_error": float(np.exp(np.mean(np.log(measured_speedups))))}
        entry["relmse_per_cloud"] = [f["relmse"] for f in finals]
        entry["spp_per_cloud"] = [f["spp"] for f in finals]
        # Per cloud, not on average: a model that misses on one validation cloud misses.
        entry["meets_targets"] = (max(entry["relmse_per_cloud"]) <= RELMSE_TARGET
                                  and max(entry["lowest_flip_per_cloud"]) <= FLIP_TARGET)
        summary["models"].append(entry)
    meeting = [m for m in summary["models"] if m["meets_targets"]]
    choice = min(meeting, key=lambda m: m["weights"]) if meeting else min(summary["models"],
                                                                           key=lambda m: m["mean_relmse"])
    summary["default"] = choice["model"]
    summary["default_reason"] = ("smallest model meeting the targets" if meeting
                                 else "no model meets the targets: the most accurate one")
    return summary


def bench_rpnn(args: argparse.Namespace) -> None:
    set_threads(args.threads)
    models = args.models or sorted(MODELS.glob("rpnn-*.safetensors"))
    if not models:
        raise RpnnError("no models to benchmark", "pass --models, or train one (rpnn train)")
    ladder = sorted({int(v) for v in args.ladder.split(",")})
    pt_ladder = sorted({int(v) for v in args.pt_ladder.split(",")})
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    loaded = [(Path(m), load_model(m)) for m in models]
    names = [p.stem if p.stem != "model" else p.parent.name for p, _ in loaded]
    if len(set(names)) != len(names):
        raise RpnnError(f"model names are not unique: {names}", "give each model file its own name")
    rows: list[dict] = []
    clouds: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        for index in range(args.clouds):
            data = validation_scene(index, Path(tmp), args.resolution, args.cloud_size_mfp, args.reference_samples)
            scene_file = parse_scene(data)
            scene = build_render_scene(scene_file)
            name = f"validation_{index}"
            # The key leaves out the VDB's temporary path: the cloud follows from the
            # scene's name (its index), the rest of the scene from the data.
            volumes = [{k: v for k, v in vol.items() if k != "vdb"} for vol in data["volumes"]]
            key = [{**data, "volumes": volumes, "render": None}, REFERENCE_SEED + index]
            reference, seconds = converged_reference(scene, key, args.reference_samples, REFERENCE_SEED + index, out,
                                                     name)
            took = f"{seconds:.0f} s of rendering" if seconds is not None else "render time not kept"
            print(f"{name}: reference {args.reference_samples} spp ({took})", flush=True)

            cloud = reference[..., 3] > CLOUD_ALPHA
            cloud_exposures = flip_exposures(reference, cloud)
            independent = render_path_traced(scene, pt_ladder[-1], NOISE_SEED + index, 256).rgba

            def errors(image: np.ndarray) -> dict:
                return dict(relmse=relmse(image, reference), flip=hdr_flip(image, reference),
                            flip_noise_free=flip_noise_free(image, reference, args.reference_samples,
                                                            independent, pt_ladder[-1]),
                            halo_brightness=halo_brightness(image, reference),
                            relmse_cloud=relmse(image, reference, mask=cloud),
                            flip_cloud=hdr_flip(image, reference, mask=cloud),
                            flip_cloud_exposures=hdr_flip(image, reference, exposures=cloud_exposures),
                            coverage=float(cloud.mean()))

            def path_tracer_rung(spp: int) -> RenderResult:
                """The path tracer's ladder image at `spp` (the same image every call)."""
                return render_path_traced(scene, spp, index, 256)

            for spp in pt_ladder:
                result = path_tracer_rung(spp)
                rows.append(dict(scene=name, label="path tracer", model="", weights=0, spp=spp,
                                 seconds=result.seconds, **errors(result.rgba)))
            path_traced = result.rgba  # the ladder's top rung
            # The reference is itself noisy: its expected contribution to every measured relMSE.
            pt_rows = rows[-len(pt_ladder):]
            noise = reference_noise(pt_rows, args.reference_samples)
            best_rpnn = (math.inf, None)  # (FLIP, image) of the best top-rung RPNN image
            for (path, model), model_name in zip(loaded, names):
                check_domain(model, scene_file, scene)
                weights = sum(p.numel() for p in model.network.parameters())
                label = f"RPNN {model_name} ({weights / 1e3:.0f}k weights)"
                render_rpnn(scene, model, 1, index, explicit_bounces=args.explicit_bounces)  # warm-up
                for spp in ladder:
                    result = render_rpnn(scene, model, spp, index, explicit_bounces=args.explicit_bounces)
                    rows.append(dict(scene=name, label=label, model=model_name, weights=weights, spp=spp,
                                     seconds=result.seconds, **errors(result.rgba)))
                    r = rows[-1]
                    print(f"  {label} {spp:4d} spp {result.seconds:6.2f} s relMSE {r['relmse']:.4g} FLIP "
                          f"{r['flip']:.4f} (noise-free reference: {r['flip_noise_free']:.4f}), halo brightness "
                          f"{r['halo_brightness']:.3f}; cloud only "
                          f"({r['coverage']:.0%} of the frame): relMSE "
                          f"{r['relmse_cloud']:.4g} FLIP {r['flip_cloud']:.4f}; FLIP with the cloud's exposure "
                          f"range {r['flip_cloud_exposures']:.4f}", flush=True)
                write_png(out / f"{name}_{model_name}.png", to_srgb8(result.rgba[..., :3]))
                best_rpnn = min(best_rpnn, (rows[-1]["flip"], result.rgba), key=lambda b: b[0])
            # The path tracer's ladder again, after the RPNN images: each rung keeps its
            # faster time, so a slow spell of this shared machine (run-to-run +-30%) during
            # the first cannot inflate a speed-up (one during an RPNN image only lowers it).
            for row in pt_rows:
                row["seconds"] = min(row["seconds"], path_tracer_rung(row["spp"]).seconds)
            clouds.append({"scene": name, "reference_samples": args.reference_samples,
                           "reference_noise_relmse": noise, "reference_noise_flip":
                           reference_noise_flip(best_rpnn[1], path_traced, pt_ladder[-1], reference,
                                                args.reference_samples)})
            print(f"  FLIP of the reference's own noise (estimate): {clouds[-1]['reference_noise_flip']:.4f}",
                  flush=True)
            _plot(rows, name, out / f"{name}.png")
    with open(out / "bench_rpnn.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    summary = summarize(rows, clouds, names, args.explicit_bounces)
    (out / "bench_rpnn.json").write_text(json.dumps(summary, indent=2) + "\n")
    print("\nmodel      weights  spp  relMSE (- ref. noise)  FLIP    cloud: relMSE  FLIP    seconds  speed-up vs PT "
          "(per cloud)  lowest FLIP (spp)  noise-free ref.  cloud's exposures (per cloud)")
    for m in summary["models"]:
        print(f"{m['model']:<10} {m['weights']:>7}  {m['spp']:>3}  {m['mean_relmse']:.4g} "
              f"({m['mean_relmse_without_reference_noise']:.2g})  {m['mean_flip']:.4f}  {m['mean_relmse_cloud']:.4g}  "
              f"{m['mean_flip_cloud']:.4f}  {m['mean_seconds']:7.2f}  "
              f"{'>=' if m['speedup_is_lower_bound'] else ''}{m['speedup_vs_path_tracer_at_equal_error']:.1f}x "
              f"({' / '.join(f'{v:.0f}' for v in m['speedup_per_cloud'])}; as measured "
              f"{m['speedup_at_equal_measured_error']:.1f}x)"
              f"  {m['mean_lowest_flip']:.4f} ({m['lowest_flip_spp']})  {m['mean_lowest_flip_noise_free']:.4f}"
              f"  {' / '.join(f'{v:.4f}' for v in m['lowest_flip_cloud_exposures_per_cloud'])}")
    floors = ", ".join(f"{c['scene']} {c['reference_noise_flip']:.4f}" for c in clouds)
    print(f"FLIP of the references' own noise (estimate): {floors}")
    print(f"default: {summary['default']} ({summary['default_reason']}); the renderer's default width is "
          f"rpnn.neural.catalogue.DEFAULT_WIDTH")
