"""`rpnn bench flicker`: frame-to-frame stability of the RPNN against path tracing at equal time.

A moving sun, then an orbiting camera, a new seed per frame; the path tracer gets the
samples that take the RPNN's time. With --frames-from, the temporal noise of EXR
sequences rendered elsewhere (e.g. by Blender through the RPNN render engine).
Temporal noise is mean(D_t^2 / (6 (M_t^2 + 0.01))) with D_t = I_(t-1) - 2 I_t + I_(t+1)
(6 s^2 in expectation for per-frame noise of variance s^2, near zero for a smooth motion)
and M_t the three frames' mean.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import tempfile
from pathlib import Path

import numpy as np

from ..process import set_threads
from ..compare import RELMSE_EPSILON
from ..errors import RpnnError
from ..image_io import read_exr, to_srgb8, write_png
from ..render import render_path_traced
from ..neural.catalogue import load_for_scene
from ..neural.renderer import render_rpnn
from ..scene.build import build_render_scene
from ..scene.format import load_scene_file
from .chart import BUNDLED
from .common import scene_copy


def _rotation_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def frame_scene(data: dict, sequence: str, frame: int, step_deg: float) -> dict:
    """The scene at `frame` of a sequence: the sun or the camera turned about +Z."""
    data = json.loads(json.dumps(data))
    rotation = _rotation_z(math.radians(step_deg * frame))
    if sequence == "sun":
        for sun in data["suns"]:
            sun["direction"] = (rotation @ np.asarray(sun["direction"], dtype=np.float64)).tolist()
    else:
        matrix = np.asarray(data["camera"]["camera_to_world"], dtype=np.float64)
        turned = np.eye(4)
        turned[:3, :3] = rotation
        data["camera"]["camera_to_world"] = (turned @ matrix).tolist()
    return data


def temporal_noise(frames: np.ndarray) -> float:
    """Relative per-frame noise variance of a sequence (T, H, W, >=3), from second differences."""
    rgb = np.asarray(frames, dtype=np.float64)[..., :3]
    second = rgb[:-2] - 2.0 * rgb[1:-1] + rgb[2:]
    mean = (rgb[:-2] + rgb[1:-1] + rgb[2:]) / 3.0
    return float(np.mean(second ** 2 / (6.0 * (mean ** 2 + RELMSE_EPSILON))))


def rendered_sequences_noise(folders: list[Path], out: Path) -> dict[str, dict]:
    """Temporal noise of each folder's EXR frames (in file-name order); writes flicker.json."""
    summary = {}
    for folder in folders:
        paths = sorted(folder.glob("*.exr"))
        if len(paths) < 3:
            raise RpnnError(f"'{folder}' holds {len(paths)} EXR frames", "render at least 3 frames into it")
        frames = np.stack([read_exr(path) for path in paths])
        summary[str(folder)] = {"frames": len(paths), "temporal_noise": temporal_noise(frames),
                                "mean": float(frames[..., :3].mean())}
        print(f"  {folder}: {len(paths)} frames, temporal noise {summary[str(folder)]['temporal_noise']:.3g}",
              flush=True)
    out.mkdir(parents=True, exist_ok=True)
    (out / "flicker.json").write_text(json.dumps({"sequences": summary}, indent=2) + "\n")
    return summary


def bench_flicker(args: argparse.Namespace) -> None:
    out = args.out
    if args.frames_from:
        rendered_sequences_noise(args.frames_from, out)
        return
    set_threads(args.threads)
    out.mkdir(parents=True, exist_ok=True)
    scene_path = args.scene or BUNDLED / "medium.json"
    rows: list[dict] = []
    summary: dict = {"scene": scene_path.name, "frames": args.frames, "step_degrees": args.step, "sequences": {}}
    with tempfile.TemporaryDirectory() as tmp:
        base = json.loads(scene_copy(scene_path, args.resolution, Path(tmp)).read_text())

        def load(sequence: str, frame: int):
            path = Path(tmp) / f"{sequence}_{frame}.json"
            path.write_text(json.dumps(frame_scene(base, sequence, frame, args.step)))
            scene_file = load_scene_file(path)
            return scene_file, build_render_scene(scene_file)

        scene_file, scene = load("sun", 0)
        model, model_path, _ = load_for_scene(args.model, scene_file, scene)
        max_bounces = scene_file.render.max_bounces
        render_path_traced(scene, 1, 0, max_bounces)  # compile and warm up
        render_rpnn(scene, model, 1, 0)
        # The fastest of three runs each: robust to other load on the machine.
        rpnn_seconds = min(render_rpnn(scene, model, args.rpnn_samples, i).seconds for i in range(3))
        probe = min(render_path_traced(scene, args.calibration_samples, i, max_bounces).seconds for i in range(3))
        pt_samples = max(1, round(args.calibration_samples * rpnn_seconds / probe))
        print(f"{model_path.stem} at {args.rpnn_samples} spp takes {rpnn_seconds:.2f} s per frame; the path tracer "
              f"gets {pt_samples} spp for the same time; {args.frames} frames, {args.step} degrees per frame",
              flush=True)
        methods = {"RPNN": lambda sc, seed: render_rpnn(sc, model, args.rpnn_samples, seed),
                   "path tracer (equal time)": lambda sc, seed: render_path_traced(sc, pt_samples, seed, max_bounces),
                   f"path tracer {args.reference_samples} spp": lambda sc, seed: render_path_traced(
                       sc, args.reference_samples, seed, max_bounces)}
        for sequence in ("sun", "camera"):
            frames: dict[str, list[np.ndarray]] = {name: [] for name in methods}
            for frame in range(args.frames):
                _, scene = load(sequence, frame)
                for name, render in methods.items():
                    result = render(scene, 1000 + frame)
                    frames[name].append(result.rgba)
                    rows.append(dict(sequence=sequence, method=name, frame=frame, seconds=result.seconds,
                                     mean=float(result.rgba[..., :3].mean())))
            entry = {}
            for name, images in frames.items():
                stack = np.stack(images)
                entry[name] = {"temporal_noise": temporal_noise(stack),
                               "seconds_per_frame": float(np.mean([r["seconds"] for r in rows if r["sequence"] ==
                                                                   sequence and r["method"] == name]))}
                strip = np.concatenate([stack[i] for i in range(0, len(stack), max(1, len(stack) // 4))], axis=1)
                write_png(out / f"{sequence}_{name.split(' (')[0].replace(' ', '_')}.png",
                          to_srgb8(strip[..., :3]))
            rpnn, pt = entry["RPNN"]["temporal_noise"], entry["path tracer (equal time)"]["temporal_noise"]
            entry["path_tracer_over_rpnn"] = pt / rpnn if rpnn > 0 else math.inf
            summary["sequences"][sequence] = entry
            print(f"  {sequence} sequence: temporal noise RPNN {rpnn:.3g}, path tracer at equal time {pt:.3g} "
                  f"({entry['path_tracer_over_rpnn']:.0f}x more); {args.reference_samples}-spp path tracer "
                  f"{entry[f'path tracer {args.reference_samples} spp']['temporal_noise']:.3g} (motion + its noise)",
                  flush=True)
    summary.update(model=model_path.stem, rpnn_samples=args.rpnn_samples, path_tracer_samples=pt_samples)
    with open(out / "flicker.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (out / "flicker.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"wrote {out / 'flicker.csv'}, {out / 'flicker.json'} and frame strips", flush=True)

