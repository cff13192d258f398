"""The sky's cost: a sky-lit render against a sun-only one, per sample and at equal noise.

One procedural cumulus, lit by a sun alone, then the sun plus a uniform blue sky, plus
the project's painted HDRI (rpnn.environment.painted_sky), rendered by the path tracer
and by the RPNN (shipped model) side by side on this machine. Noise: the relative
variance of one sample on the cloud, from two seeds' images; time: this process's CPU seconds (one
thread), which other work on the machine does not inflate; cost at equal noise = seconds per
sample x that variance. Then the RPNN's sky directions per network sample (K) under
each sky, at equal noise against K = 1. Run: `python -m rpnn.bench.sky` (prints the
tables, writes nothing).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..environment import painted_sky
from ..image_io import write_exr
from ..neural.catalogue import load_for_scene
from ..neural.renderer import render_rpnn
from ..process import set_threads
from ..render import render_path_traced
from ..scene.build import build_render_scene
from ..scene.format import load_scene_file
from ..volume.procedural import CloudShape, cumulus
from ..volume.vdb import write_float_grid

SUN = {"direction": [0.3, 0.6, -0.74], "irradiance": [3.0, 3.0, 3.0], "angle": 0.0}
SKIES = {"sun only": None, "sun + uniform sky": {"radiance": [0.3, 0.4, 0.6]},
         "sun + painted HDRI": {"map": "painted.exr"}}
GRID = 32  # the cloud's voxels per side


def _scene_file(folder: Path, sky: dict | None, resolution: int, density: float):
    h = 2.0 / GRID
    matrix = [[h, 0, 0, -1 + h / 2], [0, h, 0, -1 + h / 2], [0, 0, h, -1 + h / 2], [0, 0, 0, 1]]
    camera = {"projection": "perspective", "resolution": [resolution, resolution * 3 // 4], "focal_length_mm": 80.0,
              "camera_to_world": [[1, 0, 0, 0], [0, 0, -1, -4.5], [0, 1, 0, 0], [0, 0, 0, 1]]}
    data = {"format": "rpnn-scene", "version": 2, "suns": [SUN], "camera": camera,
            "volumes": [{"vdb": "cloud.vdb", "index_to_world": matrix, "density": density, "space": "world",
                         "albedo": [0.99] * 3, "phase": {"type": "henyey_greenstein", "g": 0.857}}],
            "sky": sky or {}, "render": {"max_bounces": 256}}
    path = folder / "scene.json"
    path.write_text(json.dumps(data))
    return load_scene_file(path)


def _noise(images: list[np.ndarray], samples: int) -> float:
    """Relative variance of one sample on the cloud (alpha > 0.5 in both images):
    E|A - B|^2 / 2 over the cloud's mean^2, times samples. The background is left out:
    a sky makes it bright and noiseless, a sun alone black."""
    cloud = (images[0][..., 3] > 0.5) & (images[1][..., 3] > 0.5)
    a, b = (image[..., :3][cloud].astype(np.float64) for image in images)
    return float(np.mean((a - b) ** 2) / 2.0 / np.mean(0.5 * (a + b)) ** 2) * samples


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", type=int, default=48, help="image width (height 3/4 of it)")
    parser.add_argument("--samples", type=int, default=32, help="path tracer samples per pixel")
    parser.add_argument("--rpnn-samples", type=int, default=8, help="RPNN samples per pixel")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--density", type=float, default=40.0)
    parser.add_argument("--directions", default="1,2,4,8", help="RPNN sky directions per sample to compare")
    args = parser.parse_args(argv)
    directions = [int(k) for k in args.directions.split(",")]
    set_threads(args.threads)
    rows = []
    per_direction = []
    with tempfile.TemporaryDirectory() as tmp:
        pixels = painted_sky(256)
        write_exr(Path(tmp) / "painted.exr", np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,))], -1))
        write_float_grid(Path(tmp) / "cloud.vdb", "density",
                         cumulus(CloudShape(resolution=GRID, noise_octaves=3), seed=5))
        for name, sky in SKIES.items():
            scene_file = _scene_file(Path(tmp), sky, args.resolution, args.density)
            scene = build_render_scene(scene_file)
            model, _, _ = load_for_scene(None, scene_file, scene)
            render_path_traced(scene, 1, 0, 256)  # compile / warm up
            render_rpnn(scene, model, 1, 0)
            for method, samples, render in (
                    ("path_trace", args.samples, lambda seed, n: render_path_traced(scene, n, seed, 256)),
                    ("rpnn", args.rpnn_samples, lambda seed, n: render_rpnn(scene, model, n, seed))):
                started = time.process_time()
                images = [render(seed, samples).rgba for seed in (1, 2)]
                seconds = (time.process_time() - started) / (2 * samples)
                rows.append((name, method, seconds, _noise(images, samples)))
            if sky is None:
                continue
            for k in directions:
                started = time.process_time()
                images = [render_rpnn(scene, model, args.rpnn_samples, seed, sky_directions=k).rgba for seed in (1, 2)]
                seconds = (time.process_time() - started) / (2 * args.rpnn_samples)
                per_direction.append((name, k, seconds, _noise(images, args.rpnn_samples)))
    base = {method: (s, v) for name, method, s, v in rows if name == "sun only"}
    print(f"{'lights':<20} {'method':<11} {'s/sample':>9} {'x sun':>6} {'relvar':>8} {'x sun':>6} "
          f"{'equal-noise x sun':>17}")
    for name, method, seconds, variance in rows:
        s0, v0 = base[method]
        print(f"{name:<20} {method:<11} {seconds:9.4f} {seconds / s0:6.2f} {variance:8.4f} {variance / v0:6.2f} "
              f"{seconds * variance / (s0 * v0):17.2f}")
    print(f"\n{'lights':<20} {'K':>3} {'s/sample':>9} {'relvar':>8} {'equal-noise x K=' + str(directions[0]):>17}")
    for name, k, seconds, variance in per_direction:
        s1, v1 = next((s, v) for n, k1, s, v in per_direction if n == name and k1 == directions[0])
        print(f"{name:<20} {k:3d} {seconds:9.4f} {variance:8.4f} {seconds * variance / (s1 * v1):17.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
