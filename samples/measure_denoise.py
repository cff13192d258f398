"""How each way of guiding OIDN scores on renders of one scene against its reference.

    rpnn render SCENE -o ref.exr --method path_trace --samples 1024 --seed 1000 --denoise off
    rpnn render SCENE -o pt16.exr --method path_trace --samples 16 --seed 1 --denoise off
    python samples/measure_denoise.py SCENE ref.exr pt16.exr [more renders ...]

Prints, per render and guide, relMSE / mean HDR-FLIP / mean over the reference's mean
(docs/denoise.md, "Measurements"). The shipped guide is `rpnn.denoise.denoise_rgba`'s.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from rpnn.compare import hdr_flip, relmse
from rpnn.denoise import _oidn, albedo_guide, denoise_rgba, normal_guide, prefiltered_coverage, scene_albedo
from rpnn.image_io import read_exr
from rpnn.scene.format import load_scene_file


def _filtered(rgba: np.ndarray, guides: dict[str, np.ndarray], clean: bool) -> np.ndarray:
    out = rgba.copy()
    out[..., :3] = np.maximum(_oidn({"color": rgba[..., :3], **guides}, clean_aux=clean, hdr=True), 0.0)
    return out


def variants(rgba: np.ndarray, albedo: np.ndarray) -> dict[str, np.ndarray]:
    """The render denoised every way docs/denoise.md compares."""
    alpha = np.clip(rgba[..., 3:4], 0.0, 1.0)
    coverage = prefiltered_coverage(rgba)
    return {
        "raw": rgba,
        "colour only": denoise_rgba(rgba),
        "noisy albedo": _filtered(rgba, {"albedo": albedo_guide(alpha, albedo)}, clean=False),
        "noisy albedo + normal": _filtered(rgba, {"albedo": albedo_guide(alpha, albedo),
                                                  "normal": normal_guide(alpha)}, clean=False),
        "prefiltered albedo, clean": _filtered(rgba, {"albedo": albedo_guide(coverage, albedo)}, clean=True),
        "prefiltered albedo + normal, clean (shipped)": denoise_rgba(rgba, albedo),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", type=Path, help="the scene file the renders are of (for the medium's albedo)")
    parser.add_argument("reference", type=Path, help="a converged render (EXR)")
    parser.add_argument("renders", type=Path, nargs="+", help="renders to denoise (EXR, --denoise off)")
    args = parser.parse_args()
    albedo = scene_albedo(load_scene_file(args.scene))
    reference = read_exr(args.reference)
    reference_mean = float(reference[..., :3].mean())
    for path in args.renders:
        for name, image in variants(read_exr(path), albedo).items():
            print(f"{path.name:16s} {name:46s} {relmse(image, reference):.4f} / {hdr_flip(image, reference):.3f} / "
                  f"{float(image[..., :3].mean()) / reference_mean:.3f}", flush=True)


if __name__ == "__main__":
    main()
