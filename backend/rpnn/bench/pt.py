"""`rpnn bench pt`: our path tracer against Cycles at equal error, same machine and threads.

Both render one scene over a ladder of sample counts; error is relMSE against the mean
of both renderers' high-sample references; the equal-error ratio at a Cycles rung is our
time for Cycles' error there (log-log interpolated) over Cycles' time.
"""

from __future__ import annotations

import argparse
import csv
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

from ..process import set_threads
from ..compare import hdr_flip, relmse
from ..cycles.runner import render_with_cycles
from ..errors import RpnnError
from ..image_io import read_exr, to_srgb8, write_exr, write_png
from ..render import render_path_traced
from ..scene.build import build_render_scene
from ..scene.format import load_scene_file
from .common import scene_copy, time_to_reach
from .memory import measure as measure_memory

DEFAULT_SCENE = Path(__file__).parents[3] / "samples" / "scenes" / "cumulus.json"


def bench_pt(args: argparse.Namespace) -> None:
    scene_path = args.scene or DEFAULT_SCENE
    try:
        ladder = sorted({int(v) for v in args.ladder.split(",")})
    except ValueError as exc:
        raise RpnnError(f"--ladder '{args.ladder}' is not a list of sample counts", "e.g. --ladder 1,2,4,8") from exc
    if len(ladder) < 2 or ladder[0] < 1:
        raise RpnnError("--ladder needs at least two positive sample counts", "e.g. --ladder 1,2,4,8")
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    set_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        scene_file = load_scene_file(scene_copy(scene_path, args.resolution, Path(tmp)))
        settings = scene_file.render
        cam = scene_file.camera
        print(f"scene {scene_path.name} at {cam.width}x{cam.height}, max bounces {settings.max_bounces}, "
              f"{args.threads} threads; ladder {ladder}, references {args.reference_samples} spp", flush=True)
        render_path_traced(build_render_scene(scene_file), 1, 0, settings.max_bounces)  # compile / warm up

        def ours(samples: int, seed: int) -> tuple[np.ndarray, float, float]:
            start = time.perf_counter()
            result = render_path_traced(build_render_scene(scene_file), samples, seed, settings.max_bounces)
            return result.rgba, time.perf_counter() - start, result.paths / result.seconds

        def cycles(samples: int, seed: int) -> tuple[np.ndarray, float]:
            path = Path(tmp) / f"cycles_{samples}_{seed}.exr"
            run = render_with_cycles(scene_file, path, samples, settings.max_bounces, args.threads, seed=seed)
            return read_exr(path), run.seconds

        ref_ours, t_ref_ours, _ = ours(args.reference_samples, 1000)
        ref_cycles, t_ref_cycles = cycles(args.reference_samples, 1000)
        reference = 0.5 * (ref_ours + ref_cycles)
        write_exr(out / "pt_reference.exr", reference)
        write_png(out / "pt_reference.png", to_srgb8(reference[..., :3]))
        agreement = relmse(ref_ours, ref_cycles)
        rows = []
        for spp in ladder:
            image, seconds, pps = ours(spp, 1)
            top_image = image
            rows.append(dict(renderer="ours", spp=spp, seconds=seconds, paths_per_second=pps,
                             relmse=relmse(image, reference), flip=hdr_flip(image, reference)))
            image, seconds = cycles(spp, 1)
            rows.append(dict(renderer="cycles", spp=spp, seconds=seconds,
                             paths_per_second=spp * cam.width * cam.height / seconds,
                             relmse=relmse(image, reference), flip=hdr_flip(image, reference)))
            print(f"  {spp:5d} spp  ours {rows[-2]['seconds']:7.2f} s relMSE {rows[-2]['relmse']:.4g}   "
                  f"cycles {rows[-1]['seconds']:7.2f} s relMSE {rows[-1]['relmse']:.4g}", flush=True)
        threads = numba.get_num_threads()
        thread_scaling = None
        if threads > 1:
            # Our top rung again on one thread: the same image, so only the time differs.
            numba.set_num_threads(1)
            one_thread_image, one_thread_seconds, _ = ours(ladder[-1], 1)
            numba.set_num_threads(threads)
            top_seconds = rows[-2]["seconds"]
            thread_scaling = one_thread_seconds / top_seconds
            if not np.array_equal(one_thread_image, top_image):
                raise RuntimeError("the path tracer's image changed with the thread count: it must not")
            print(f"  thread scaling at {ladder[-1]} spp: 1 thread {one_thread_seconds:.2f} s, {threads} threads "
                  f"{top_seconds:.2f} s: {thread_scaling:.2f}x (images identical)", flush=True)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    with open(out / "bench_pt.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    mine = [r for r in rows if r["renderer"] == "ours"]
    theirs = [r for r in rows if r["renderer"] == "cycles"]
    times = np.array([r["seconds"] for r in mine])
    errors = np.array([r["relmse"] for r in mine])
    print("\nequal-error time ratio ours/Cycles (< 1: we are faster)")
    ratios = []
    for r in theirs:
        t = time_to_reach(r["relmse"], times, errors)
        ratios.append(t / r["seconds"])
        print(f"  Cycles {r['spp']:5d} spp relMSE {r['relmse']:.4g}: Cycles {r['seconds']:.2f} s, ours {t:.2f} s, "
              f"ratio {ratios[-1]:.3f}")
    # Asymptotic ratio, start-up costs excluded: time per sample (slope of a line fit
    # of seconds against spp) times error x samples (per-sample variance, from the two
    # highest rungs, where the reference's own noise matters least).
    def per_sample_cost(renderer_rows: list[dict]) -> tuple[float, float]:
        spp = np.array([r["spp"] for r in renderer_rows], dtype=np.float64)
        seconds = np.array([r["seconds"] for r in renderer_rows])
        slope = float(np.polyfit(spp, seconds, 1)[0])
        variance = float(np.mean([r["relmse"] * r["spp"] for r in renderer_rows[-2:]]))
        return slope, variance

    slope_ours, var_ours = per_sample_cost(mine)
    slope_cycles, var_cycles = per_sample_cost(theirs)
    asymptotic = (slope_ours * var_ours) / (slope_cycles * var_cycles)
    print(f"  asymptotic (no start-up): ours {slope_ours * 1e3:.2f} ms/spp x relMSE*spp {var_ours:.3g}, "
          f"Cycles {slope_cycles * 1e3:.2f} ms/spp x {var_cycles:.3g}: ratio {asymptotic:.3f}")
    memory = measure_memory(512)
    summary = {
        "median_equal_error_ratio": float(np.median(ratios)),
        "ratio_at_most_samples": ratios[-1],
        "asymptotic_ratio_without_startup": asymptotic,
        "ours_paths_per_second": float(np.median([r["paths_per_second"] for r in mine])),
        "ours_threads": threads,
        "ours_speedup_over_one_thread": thread_scaling,
        "cycles_paths_per_second": float(np.median([r["paths_per_second"] for r in theirs])),
        "reference_agreement_relmse": agreement,
        "reference_seconds": {"ours": t_ref_ours, "cycles": t_ref_cycles},
        "peak_rss_mb_this_run": peak_mb,
        "peak_rss_mb_512_cubed": memory["peak_rss_mb"],
    }
    (out / "bench_pt.json").write_text(json.dumps(summary, indent=2))
    print(f"\nmedian equal-error ratio ours/Cycles: {summary['median_equal_error_ratio']:.3f}")
    print(f"asymptotic ratio without start-up costs: {asymptotic:.3f}")
    print(f"paths/s: ours {summary['ours_paths_per_second']:.0f}, Cycles {summary['cycles_paths_per_second']:.0f}")
    print(f"reference agreement relMSE(ours, Cycles) at {args.reference_samples} spp: {agreement:.3g}")
    print(f"peak memory: this run {peak_mb:.0f} MB; 512^3 grid load + render {memory['peak_rss_mb']:.0f} MB")
    print(f"wrote {out / 'bench_pt.csv'} and {out / 'bench_pt.json'}")
    sys.stdout.flush()
