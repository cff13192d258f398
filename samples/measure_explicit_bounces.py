"""The RPNN's error with 0 and 1 explicit bounces at low sample counts, raw and denoised,
on held-out clouds (the generalization bench's cases, white by default), against
converged references.

    python samples/measure_explicit_bounces.py --out OUT [--resolution 128] [--samples 1,4,16] [--albedo 1.0]

Prints per case, bounces and samples: seconds, relMSE / mean HDR-FLIP / mean ratio, raw
and denoised (docs/rpnn.md, "Explicit bounces at low sample counts"). References are
kept in OUT and reused.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from rpnn.compare import hdr_flip, relmse
from rpnn.denoise import denoise_for_scene
from rpnn.image_io import read_exr, write_exr
from rpnn.neural.catalogue import model_for_scene
from rpnn.neural.model_io import load_model
from rpnn.neural.renderer import render_rpnn
from rpnn.process import set_threads
from rpnn.render import render_path_traced
from rpnn.scene.build import build_render_scene
from rpnn.scene.format import parse_scene
from rpnn.bench.common import name_list
from rpnn.bench.generalization import HG, MAX_BOUNCES, case_scene

CASES = {"cloud0-30mfp": (0, 30.0), "cloud0-300mfp": (0, 300.0), "cloud1-300mfp": (1, 300.0),
         "cloud0-1000mfp": (0, 1000.0)}


def _metrics(image: np.ndarray, reference: np.ndarray) -> str:
    ratio = float(image[..., :3].mean()) / float(reference[..., :3].mean())
    return f"{relmse(image, reference):.4f} / {hdr_flip(image, reference):.3f} / {ratio:.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--samples", default="1,4,16")
    parser.add_argument("--reference-samples", type=int, default=1024)
    parser.add_argument("--albedo", type=float, default=1.0, help="the clouds' single-scattering albedo")
    parser.add_argument("--cases", type=name_list(CASES, "case"), default=list(CASES),
                        help="comma-separated, from: " + ",".join(CASES))
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    set_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.cases:
        index, size = CASES[name]
        data = case_scene(index, args.out, args.resolution, args.albedo, {"type": HG, "g": 0.857}, size)
        scene_file = parse_scene(data)
        scene = build_render_scene(scene_file)
        reference_path = args.out / (f"reference_{index}_{size:g}_a{args.albedo:g}_{args.resolution}_"
                                     f"{args.reference_samples}.exr")
        if not reference_path.exists():
            write_exr(reference_path, render_path_traced(scene, args.reference_samples, 1000, MAX_BOUNCES).rgba)
        reference = read_exr(reference_path)
        model_path = model_for_scene(None, scene_file, scene)
        model = load_model(model_path)
        render_rpnn(scene, model, 1, 0, explicit_bounces=1)  # warm up: kernels, mip levels
        for bounces in (0, 1):
            for samples in (int(s) for s in args.samples.split(",")):
                started = time.perf_counter()
                image = render_rpnn(scene, model, samples, 1, explicit_bounces=bounces).rgba
                seconds = time.perf_counter() - started
                denoised = denoise_for_scene(image, scene_file)
                print(json.dumps({"case": name, "model": model_path.stem,
                                  "explicit_bounces": bounces, "samples": samples, "seconds": round(seconds, 2),
                                  "raw": _metrics(image, reference), "denoised": _metrics(denoised, reference)}),
                      flush=True)


if __name__ == "__main__":
    main()
