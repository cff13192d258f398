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
from ..volume.generators import GENERATORS, HELD_OUT
from ..volume.vdb import write_float_grid
from .common import cached_reference, converged_rung, error_without_reference_noise, reference_noise

RELMSE_TARGET = 0.01
FLIP_TARGET = 0.05
BENCH_SEED_OFFSET = 500_000  # beyond every validation shard seed as well
REFERENCE_SEED = 10_000
NOISE_SEED = 20_000  # the path-traced image that adds reference-like noise (flip_noise_free)
CLOUD_ALPHA = 0.01  # reference alpha above it: the cloud's pixels; below it: its thin halo


def validation_scene(index: int, folder: Path, resolution: int, size_mfp: float, samples: int,
                     generator: str = "cumulus", albedo: float = 0.99) -> dict:
    """Validation cloud `index` of `generator` (rpnn.volume.generators) at `albedo`, with
    a random sun; its VDB is written into `folder`. Cumulus clouds are the bench's
    original ones, frame-filling shapes seen from the side; other generators draw random
    parameters over their documented ranges and are seen from 25 degrees above."""
    position = list(GENERATORS).index(generator)
    rng = np.random.default_rng(SPLIT_SEEDS["validation"] + BENCH_SEED_OFFSET + 1000 * position + index)
    if generator == "cumulus":
        blobs = int(rng.integers(10, 20))
        values = GENERATORS["cumulus"].make(64, int(rng.integers(1 << 31)), blobs=blobs, noise_octaves=4)
    else:
        values = GENERATORS[generator].random(rng, 64)
    vdb = folder / f"validation_{generator}_{index}.vdb"
    write_float_grid(vdb, "density", values)
    h = 2.0 / values.shape[0]
    matrix = (np.diag([h, h, h, 1.0]) + np.array([[0, 0, 0, -1 + 0.5 * h]] * 3 + [[0, 0, 0, 0]])).tolist()
    extinction = size_mfp / 2.0
    theta = rng.uniform(0.2, 1.2)  # sun elevation
    phi = rng.uniform(0, 2 * math.pi)
    toward_sun = [math.cos(theta) * math.cos(phi), math.cos(theta) * math.sin(phi), math.sin(theta)]
    if generator == "cumulus":
        # The grid spans [-1, 1]^3; an 80 mm lens 3 units away frames the cloud inside it.
        focal, camera_to_world = 80.0, [[1, 0, 0, 0], [0, 0, -1, -3.0], [0, 1, 0, 0], [0, 0, 0, 1]]
    else:
        # 3.5 units away, 25 degrees above the horizon, looking at the origin: a 50 mm lens frames the grid.
        c, s_ = math.cos(math.radians(25.0)), math.sin(math.radians(25.0))
        focal, camera_to_world = 50.0, [[1, 0, 0, 0], [0, s_, -c, -3.5 * c], [0, c, s_, 3.5 * s_], [0, 0, 0, 1]]
    digest = hashlib.sha256(values.tobytes()).hexdigest()[:16]  # a changed generator is another cloud
    original = generator == "cumulus" and albedo == 0.99  # the bench's clouds before there were generators
    return {
        "format": "rpnn-scene", "version": 1,
        "volumes": [{"name": f"validation {index}" if original else
                     f"validation {generator} {index} (grid {digest}), albedo {albedo:g}",
                     "vdb": str(vdb), "index_to_world": matrix, "object_to_world": matrix, "density": extinction,
                     "space": "world", "albedo": [albedo] * 3, "phase": {"type": "henyey_greenstein", "g": 0.857}}],
        "suns": [{"direction": [-c for c in toward_sun], "irradiance": [3.0] * 3, "angle": 0.0}],
        "sky": {"radiance": [0.0, 0.0, 0.0]},
        "camera": {"projection": "perspective", "resolution": [resolution, resolution], "focal_length_mm": focal,
                   "camera_to_world": camera_to_world},
        "render": {"method": "path_trace", "samples": samples, "seed": 0, "max_bounces": 256},
    }


def converged_reference(scene: RenderScene, key: object, samples: int, seed: int, out: Path,
                        name: str, max_bounces: int = 256) -> tuple[np.ndarray, float | None]:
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
        key, samples, lambda spp, previous: render_path_traced(scene, spp, seed, max_bounces, previous=previous),
        out, name, preview=False)
    traced = hashlib.sha256(np.packbits(halo).tobytes()).hexdigest()
    forced, forced_seconds = cached_reference(
        [key, "forced where a pilot ray missed", traced], samples,
        lambda spp, previous: render_path_traced(scene, spp, seed, max_bounces, previous=previous,
                                               estimators=estimators),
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
                    path_traced: np.ndarray, path_traced_samples: int, mask: np.ndarray | None = None) -> float:
    """FLIP of `image` against the reference with the reference's noise extrapolated away.

    Blends (1 - c) reference + c path_traced of an independent path-traced image have
    f = (1 - c)^2 + c^2 R / p = 1, 2, 3 times the reference's noise variance (R, p the
    sample counts); FLIP against them is fitted linearly in f and read at f = 0. An
    estimate: it removes most, not all, of the reference noise's share (docs/benchmarks.md).
    FLIP is averaged over the pixels of `mask` if given."""
    ratio = reference_samples / path_traced_samples
    factors = (1.0, 2.0, 3.0)
    flips = []
    for f in factors:
        c = (1.0 + math.sqrt(1.0 + (1.0 + ratio) * (f - 1.0))) / (1.0 + ratio) if f > 1.0 else 0.0
        flips.append(hdr_flip(image, (1.0 - c) * reference + c * path_traced, mask))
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


def validation_clouds(generators: list[str], per_generator: int, albedos: list[float]) -> list[dict]:
    """The bench's clouds: `per_generator` clouds of each generator, each at every
    albedo. Seeds follow a cloud's generator and number, not the selection, so a subset
    renders the same clouds; the original cumulus clouds at albedo 0.99 keep their names."""
    unknown = [g for g in generators if g not in GENERATORS]
    if unknown:
        raise RpnnError(f"--generators: unknown generator {', '.join(unknown)}", f"choose from {', '.join(GENERATORS)}")
    clouds = []
    for generator in generators:
        for k in range(per_generator):
            for albedo in albedos:
                original = generator == "cumulus" and albedo == 0.99
                scene = f"validation_{k}" if original else f"validation_{generator}_{k}_albedo_{albedo:g}"
                clouds.append({"scene": scene,
                               "generator": generator, "cloud": k, "albedo": albedo, "held_out": generator == HELD_OUT,
                               "seed_index": 1000 * list(GENERATORS).index(generator) + k})
    return clouds


def _meets_targets(relmse_per_cloud: list[float], lowest_flip_per_cloud: list[float]) -> bool:
    # Per cloud, not on average: a model that misses on one validation cloud misses.
    return max(relmse_per_cloud) <= RELMSE_TARGET and max(lowest_flip_per_cloud) <= FLIP_TARGET


def summarize(rows: list[dict], clouds: list[dict], names: list[str], explicit_bounces: int) -> dict:
    """Per model: the converged rung's errors and speed-up, the lowest FLIP per cloud,
    whether it meets the targets on every cloud it renders, the same per generator and
    albedo (`per_generator`, the held-out generator marked), the clouds it refused; and
    the default model (the smallest that meets the targets, else the most accurate by
    relMSE)."""
    summary = {"relmse_target": RELMSE_TARGET, "flip_target": FLIP_TARGET, "explicit_bounces": explicit_bounces,
               "clouds": clouds, "models": []}
    for model_name in names:
        finals, speedups, measured_speedups, denoised, best_flips, best_noise_free = [], [], [], [], [], []
        best_cloud_exposures, rendered, refused = [], [], []
        resolved = True
        for cloud in clouds:
            name = cloud["scene"]
            noise = cloud["reference_noise_relmse"]
            ladder_rows = [dict(r, relmse_without_reference_noise=error_without_reference_noise(r["relmse"], noise)[0])
                           for r in rows if r["scene"] == name and r["model"] == model_name]
            if not ladder_rows:
                refused.append(name)
                continue
            rendered.append(cloud)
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
        if not finals:
            summary["models"].append({"model": model_name, "refused": refused, "meets_targets": False,
                                      "mean_relmse": math.inf, "weights": math.inf, "per_generator": []})
            continue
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
                 "speedup_at_equal_measured_error": float(np.exp(np.mean(np.log(measured_speedups)))),
                 "clouds_rendered": [c["scene"] for c in rendered], "refused": refused}
        entry["relmse_per_cloud"] = [f["relmse"] for f in finals]
        entry["spp_per_cloud"] = [f["spp"] for f in finals]
        entry["meets_targets"] = _meets_targets(entry["relmse_per_cloud"], entry["lowest_flip_per_cloud"])
        groups: dict[tuple, list[int]] = {}
        for i, cloud in enumerate(rendered):
            groups.setdefault((cloud["generator"], cloud["albedo"]), []).append(i)
        entry["per_generator"] = [
            {"generator": generator, "albedo": albedo, "held_out": generator == HELD_OUT, "clouds": len(members),
             "mean_relmse": float(np.mean([entry["relmse_per_cloud"][i] for i in members])),
             "max_relmse": float(max(entry["relmse_per_cloud"][i] for i in members)),
             "mean_lowest_flip": float(np.mean([entry["lowest_flip_per_cloud"][i] for i in members])),
             "max_lowest_flip": float(max(entry["lowest_flip_per_cloud"][i] for i in members)),
             "mean_brightness": float(np.mean([finals[i]["brightness"] for i in members])),
             "meets_targets": _meets_targets([entry["relmse_per_cloud"][i] for i in members],
                                             [entry["lowest_flip_per_cloud"][i] for i in members])}
            for (generator, albedo), members in groups.items()]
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
        for spec in validation_clouds(args.generators, args.clouds, args.albedos):
            index, name = spec["seed_index"], spec["scene"]
            data = validation_scene(spec["cloud"], Path(tmp), args.resolution, args.cloud_size_mfp,
                                    args.reference_samples, spec["generator"], spec["albedo"])
            scene_file = parse_scene(data)
            scene = build_render_scene(scene_file)
            # The key leaves out the VDB's temporary path: the cloud follows from the
            # scene's name (its index), the rest of the scene from the data.
            volumes = [{k: v for k, v in vol.items() if k != "vdb"} for vol in data["volumes"]]
            key = [{**data, "volumes": volumes, "render": None}, REFERENCE_SEED + index]
            reference, seconds = converged_reference(scene, key, args.reference_samples, REFERENCE_SEED + index, out,
                                                     name)
            took = f"{seconds:.0f} s of rendering" if seconds is not None else "render time not kept"
            print(f"{name}: {spec['generator']}{' (held out)' if spec['held_out'] else ''} cloud "
                  f"{spec['cloud']}, albedo {spec['albedo']:g}: reference {args.reference_samples} spp ({took})",
                  flush=True)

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
                            coverage=float(cloud.mean()),
                            brightness=float(image[..., :3].mean() / max(reference[..., :3].mean(), 1e-30)))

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
            refused = {}
            for (path, model), model_name in zip(loaded, names):
                try:
                    check_domain(model, scene_file, scene)
                except RpnnError as exc:  # e.g. an albedo outside the model's range
                    refused[model_name] = exc.problem
                    print(f"  {model_name} refuses {name}: {exc.problem}", flush=True)
                    continue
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
            floor = (reference_noise_flip(best_rpnn[1], path_traced, pt_ladder[-1], reference, args.reference_samples)
                     if best_rpnn[1] is not None else math.nan)
            clouds.append({**spec, "reference_samples": args.reference_samples, "reference_noise_relmse": noise,
                           "reference_noise_flip": floor, "refused": refused})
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
        if "spp" not in m:
            print(f"{m['model']:<10} refused every cloud")
            continue
        print(f"{m['model']:<10} {m['weights']:>7}  {m['spp']:>3}  {m['mean_relmse']:.4g} "
              f"({m['mean_relmse_without_reference_noise']:.2g})  {m['mean_flip']:.4f}  {m['mean_relmse_cloud']:.4g}  "
              f"{m['mean_flip_cloud']:.4f}  {m['mean_seconds']:7.2f}  "
              f"{'>=' if m['speedup_is_lower_bound'] else ''}{m['speedup_vs_path_tracer_at_equal_error']:.1f}x "
              f"({' / '.join(f'{v:.0f}' for v in m['speedup_per_cloud'])}; as measured "
              f"{m['speedup_at_equal_measured_error']:.1f}x)"
              f"  {m['mean_lowest_flip']:.4f} ({m['lowest_flip_spp']})  {m['mean_lowest_flip_noise_free']:.4f}"
              f"  {' / '.join(f'{v:.4f}' for v in m['lowest_flip_cloud_exposures_per_cloud'])}")
    print(f"\nper generator (targets: relMSE <= {RELMSE_TARGET}, lowest FLIP <= {FLIP_TARGET} on every cloud)")
    print("model      generator            albedo  clouds  relMSE mean (max)   lowest FLIP mean (max)  brightness  "
          "targets")
    for m in summary["models"]:
        for g in m["per_generator"]:
            label = g["generator"] + (" (held out)" if g["held_out"] else "")
            print(f"{m['model']:<10} {label:<20} {g['albedo']:>6g}  {g['clouds']:>6}  {g['mean_relmse']:.4g} "
                  f"({g['max_relmse']:.4g})  {g['mean_lowest_flip']:.4f} ({g['max_lowest_flip']:.4f})"
                  f"       {g['mean_brightness']:.3f}       {'met' if g['meets_targets'] else 'missed'}")
        if m["refused"]:
            print(f"{m['model']:<10} refused: {', '.join(m['refused'])}")
    floors = ", ".join(f"{c['scene']} {c['reference_noise_flip']:.4f}" for c in clouds)
    print(f"FLIP of the references' own noise (estimate): {floors}")
    print(f"default: {summary['default']} ({summary['default_reason']}); the renderer's default width is "
          f"rpnn.neural.catalogue.DEFAULT_WIDTH")
