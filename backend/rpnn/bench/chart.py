"""`rpnn bench chart`: error against time for every method on the benchmark scenes.

Per scene (default: samples/bench/*.json, rpnn.bench.scenes): a cached converged
reference, then ladders of our path tracer, Cycles and the RPNN with every model (the
paper's estimator); per metric the default model's converged error and the speed-ups at
equal error (`--resummarize` recomputes them from OUT/chart.csv). Writes chart.csv,
chart.json, chart.md and PNGs; docs/benchmarks.md.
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
from ..compare import hdr_flip, relmse
from ..cycles.runner import render_with_cycles
from ..errors import RpnnError
from ..image_io import read_exr, to_srgb8, write_exr, write_png
from ..neural.model_io import load_model
from ..render import render_path_traced
from ..neural.catalogue import MODELS, select_model
from ..neural.domain import check_domain, cloud_size_mfp
from ..neural.renderer import render_rpnn
from ..scene.build import build_render_scene
from ..scene.format import SceneFile, load_scene_file
from .common import (cached_reference, converged_rung, error_without_reference_noise, reference_noise, scene_copy,
                     time_to_reach)

BUNDLED = Path(__file__).resolve().parents[3] / "samples" / "bench"
REFERENCE_SEED = 10_000
LADDER_SEED = 1


def _ladder(text: str, option: str) -> list[int]:
    try:
        ladder = sorted({int(v) for v in text.split(",")})
    except ValueError as exc:
        raise RpnnError(f"{option} '{text}' is not a list of sample counts", f"e.g. {option} 1,2,4,8") from exc
    if len(ladder) < 2 or ladder[0] < 1:
        raise RpnnError(f"{option} needs at least two positive sample counts", f"e.g. {option} 1,2,4,8")
    return ladder


def _reference(scene_file: SceneFile, samples: int, out: Path, name: str) -> tuple[np.ndarray, float | None]:
    """The converged reference, kept in OUT and reused (or continued to more samples)
    while the scene, its VDB contents and the bounce limit stay the same."""
    data = json.loads(scene_file.path.read_text())
    data.pop("render", None)
    for volume in data["volumes"]:  # the grid's contents, not where this checkout keeps it
        volume["vdb"] = hashlib.sha256(Path(volume["vdb"]).read_bytes()).hexdigest()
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
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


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
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=7)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.savefig(path)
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
        return {"value": time_to_reach(target, times, errors) / rpnn_row["seconds"], "kind": "interpolated"}
    if metric == "flip":
        return {"value": float(times.max()) / rpnn_row["seconds"], "kind": "at least"}
    slope = math.log(errors[-1] / errors[-2]) / math.log(times[-1] / times[-2])
    if slope > -0.5:
        return {"value": None, "kind": "not reached"}
    seconds = float(errors[-1] * times[-1] / target)  # relMSE x time constant from the last rung
    return {"value": seconds / rpnn_row["seconds"], "kind": "extrapolated"}


def bench_chart(args: argparse.Namespace) -> None:
    if args.resummarize:
        resummarize(args.out)
        return
    set_threads(args.threads)
    scenes = args.scenes or sorted(BUNDLED.glob("*.json"))
    if not scenes:
        raise RpnnError(f"no benchmark scenes in '{BUNDLED}'", "pass --scenes, or run samples/make_samples.py")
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
        for scene_path in scenes:
            name = Path(scene_path).stem
            scene_file = load_scene_file(scene_copy(Path(scene_path), args.resolution, Path(tmp), f"{name}.json"))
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
            for spp in [] if args.no_cycles else cycles_ladder:
                exr = Path(tmp) / f"{name}_cycles_{spp}.exr"
                run = render_with_cycles(scene_file, exr, spp, max_bounces, args.threads, seed=LADDER_SEED)
                record("Cycles", "cycles", spp, run.seconds, read_exr(exr))
            default = select_model(cloud_size_mfp(scene)).stem if args.models is None else model_paths[0].stem
            series = [(f"RPNN {stem}", stem, 4) for stem in models]
            series.append(("RPNN default, no fallback", default, 0))
            warnings = check_domain(models[default], scene_file, scene)
            for label, stem, fallback_paths in series:
                model = models[stem]
                check_domain(model, scene_file, scene)
                render_rpnn(scene, model, 1, 0, fallback_paths=fallback_paths)  # warm up
                for spp in rpnn_ladder:
                    result = render_rpnn(scene, model, spp, LADDER_SEED, fallback_paths=fallback_paths)
                    record(label, "rpnn", spp, result.seconds, result.rgba, model=stem,
                           fallback_fraction=result.fallback_fraction)
                if stem == default and fallback_paths:
                    write_png(out / f"{name}_rpnn.png", to_srgb8(result.rgba[..., :3]))
                    write_exr(out / f"{name}_rpnn.exr", result.rgba, {"fallback": result.fallback})
            _plot(rows, name, title, out / f"{name}.png")
            summary["scenes"].append(scene_entry(rows, name, default, args.reference_samples,
                                                 {"title": title, "warnings": warnings,
                                                  "reference_seconds": reference_seconds}))
    write_results(out, rows, summary)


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
                         int(v) if k == "spp" else v) for k, v in r.items()} for r in csv.DictReader(f)]
        summary = json.loads((out / "chart.json").read_text())
    except FileNotFoundError as exc:
        raise RpnnError(f"{exc.filename} is missing", "run rpnn bench chart into that folder first") from exc
    keep = ("title", "warnings", "reference_seconds")
    summary["scenes"] = [scene_entry(rows, s["scene"], s["default_model"], summary["reference_samples"],
                                     {k: s[k] for k in keep}) for s in summary["scenes"]]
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
    entry = {"scene": scene, "default_model": default, **facts, "reference_noise_relmse": noise,
             "fallback_fraction": rpnn_rows[-1]["fallback_fraction"]}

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
    labels = list(dict.fromkeys(r["label"] for r in rows if r["scene"] == scene))
    entry["lowest_error"] = {label: {m: min(r[m] for r in series(label)) for m in ("relmse", "flip")}
                             for label in labels}
    return entry


def summary_table(summary: dict) -> str:
    """Markdown: per scene and metric the default RPNN's converged error and the
    equal-error speed-ups there; then every method's lowest error."""
    def ratio(speedup: dict | None, lower_bound: bool = False) -> str:
        if speedup is None or speedup["value"] is None:
            return "—" if speedup is None else "n/r"
        value = speedup["value"]
        text = f"{value:.0f}×" if value >= 10 else f"{value:.1f}×"
        kind = "at least" if lower_bound and speedup["kind"] in ("interpolated", "extrapolated") else speedup["kind"]
        return {"interpolated": text, "extrapolated": "~" + text, "at least": "≥ " + text}[kind]

    def pair(m: dict, lower_bound: bool = False) -> str:
        return f"{ratio(m['speedup_vs_path_tracer'], lower_bound)} / {ratio(m['speedup_vs_cycles'], lower_bound)}"

    lines = ["| scene | RPNN model | fallback | relMSE − reference noise (spp, s) | speed-up vs PT / Cycles "
             "(as measured) | FLIP (spp, s) | speed-up vs PT / Cycles | reference noise (relMSE) |",
             "|---|---|---:|---|---|---|---|---:|"]
    for s in summary["scenes"]:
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
    return "\n".join(lines) + "\n"
