"""The RPNN on clouds it was not trained on: the targets of docs/benchmarks.md, "Generalization".

Clouds of the held-out generator (rpnn.volume.generators.HELD_OUT: no model trains on
it) at 128², one sun, black sky, each over the cases below: an albedo ladder at
g = 0.857, g at albedo 1, cloud sizes at albedo 1, and a Mie cloud. Per case a converged
path-traced reference (delta tracking with a forced first scattering in the halo, as
`rpnn bench rpnn`; max_bounces 16384) and the RPNN at the renderer's defaults for its
sample count (the shipped model the scene needs, or --model); printed and written to
OUT/generalization.json: mean ratio, relMSE and HDR-FLIP, the last two with the
reference's noise removed (an independent path-traced image measures it), and whether
the targets (mean within 3%, relMSE <= 0.01, FLIP <= 0.05) hold. Refusals are reported
as such. References are kept in OUT and reused. Run:
`python -m rpnn.bench.generalization --out bench-out/generalization`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..compare import hdr_flip, relmse
from ..errors import RpnnError
from ..image_io import to_srgb8, write_png
from ..neural.catalogue import load_for_scene
from ..neural.domain import cloud_size_mfp
from ..neural.plan import explicit_bounces_for
from ..neural.renderer import render_rpnn
from ..process import set_threads
from ..render import render_path_traced
from ..scene.build import RenderScene, build_render_scene
from ..scene.format import SceneFile, parse_scene
from ..volume.generators import HELD_OUT
from .common import reference_noise
from .rpnn import converged_reference, flip_noise_free, validation_scene

# (albedo, phase function, cloud size in mean free paths as the model's domain measures
# it: domain.cloud_size_mfp, the volume box's largest extent at the peak extinction). The
# issue's cases (HG g), then a Mie cloud (Blender's default droplet, 20 um): refused by a
# model whose domain does not record Mie (docs/benchmarks.md, "Generalization").
HG = "henyey_greenstein"
CASES = [(1.0, {"type": HG, "g": 0.857}, 300.0), (0.95, {"type": HG, "g": 0.857}, 300.0),
         (0.85, {"type": HG, "g": 0.857}, 300.0), (1.0, {"type": HG, "g": 0.0}, 300.0),
         (1.0, {"type": HG, "g": 0.5}, 300.0), (1.0, {"type": HG, "g": 0.857}, 30.0),
         (1.0, {"type": HG, "g": 0.857}, 1000.0), (1.0, {"type": "mie", "diameter_um": 20.0}, 300.0)]
MAX_BOUNCES = 16384  # cut-off bias about 1% at 2000 mfp, less below (docs/rpnn.md, "Density")
MEAN_TOLERANCE, RELMSE_TARGET, FLIP_TARGET = 0.03, 0.01, 0.05
TARGETS = {"mean": MEAN_TOLERANCE, "relmse": RELMSE_TARGET, "flip": FLIP_TARGET}
NOISE_SEED = 20_000  # the independent path-traced image that measures the reference's noise


def phase_label(phase: dict) -> str:
    return f"g{phase['g']:g}" if phase["type"] == HG else f"mie{phase['diameter_um']:g}um"


def case_scene(index: int, folder: Path, resolution: int, albedo: float, phase: dict, size_mfp: float) -> dict:
    """Held-out validation cloud `index` with the case's material, framed by a 100 mm
    lens (the held-out clouds fill the middle of their grid)."""
    data = validation_scene(index, folder, resolution, 2.0 * size_mfp, 1, generator=HELD_OUT, albedo=albedo)
    volume = data["volumes"][0]
    volume["phase"] = dict(phase)
    volume["name"] += f", {phase_label(phase)}, {size_mfp:g} mfp"
    data["camera"]["focal_length_mm"] = 100.0
    data["render"]["max_bounces"] = MAX_BOUNCES
    # validation_scene's density spans the grid; rescale to the size the domain check measures.
    scene_file = parse_scene(data)
    volume["density"] *= size_mfp / cloud_size_mfp(build_render_scene(scene_file))
    return data


def measure_case(args: argparse.Namespace, index: int, albedo: float, phase: dict, size_mfp: float) -> dict:
    name = f"held_out_{index}_a{albedo:g}_{phase_label(phase)}_{size_mfp:g}mfp"
    data = case_scene(index, args.out, args.resolution, albedo, phase, size_mfp)
    scene_file = parse_scene(data)
    scene = build_render_scene(scene_file)
    row = {"case": name, "cloud": index, "albedo": albedo, "phase": phase, "size_mfp": size_mfp}
    reference, seconds, independent = case_references(args, scene, {"scene": data, "bounces": MAX_BOUNCES}, name)
    noise = reference_relmse_noise(args, reference, independent)
    row.update(reference_seconds=seconds, reference_relmse_noise=noise)
    return {**row, **rpnn_row(args, scene_file, scene, name, reference, independent, noise)}


def case_references(args: argparse.Namespace, scene: RenderScene, key: dict,
                    name: str) -> tuple[np.ndarray, float | None, np.ndarray]:
    """A case's converged reference of args.reference_samples (kept in args.out as `name`
    under `key`), its seconds, and the independent path-traced image of args.noise_samples
    that measures its noise (reference_relmse_noise)."""
    reference, seconds = converged_reference(scene, key, args.reference_samples, 7, args.out, name,
                                             max_bounces=MAX_BOUNCES)
    independent = render_path_traced(scene, args.noise_samples, NOISE_SEED, MAX_BOUNCES).rgba
    return reference, seconds, independent


def reference_relmse_noise(args: argparse.Namespace, reference: np.ndarray, independent: np.ndarray,
                           mask: np.ndarray | None = None) -> float:
    """The relMSE the reference's own noise adds to every error measured against it over
    `mask`'s pixels (all without one), from the independent image's relMSE against it."""
    return reference_noise([{"relmse": relmse(independent, reference, mask=mask), "spp": args.noise_samples}],
                           args.reference_samples)


def rpnn_row(args: argparse.Namespace, scene_file: SceneFile, scene: RenderScene, name: str, reference: np.ndarray,
             independent: np.ndarray, noise: float, mask: np.ndarray | None = None) -> dict:
    """The RPNN's render of a case at args.samples with the renderer's defaults, scored
    against the reference over `mask`'s pixels (all without one): mean ratio, relMSE and
    FLIP without the reference's noise (`noise`: its relMSE; `independent`: a path-traced
    image of args.noise_samples), and whether the targets hold. A refusal is a row naming
    it; with args.references_only nothing is rendered."""
    if args.references_only:
        return {"skipped": "references only"}
    try:
        model, path, warnings = load_for_scene(args.model, scene_file, scene)
    except RpnnError as exc:
        return {"refused": str(exc).strip().splitlines()[0]}
    bounces = explicit_bounces_for(args.samples, model.network.config.conditioned)
    image = render_rpnn(scene, model, args.samples, 1, explicit_bounces=bounces)
    write_png(args.out / f"{name}_rpnn.png", to_srgb8(image.rgba[..., :3]))
    pixels = np.ones(reference.shape[:2], dtype=bool) if mask is None else mask
    rgb, ref = image.rgba[..., :3].astype(np.float64), reference[..., :3].astype(np.float64)
    ratio = float(rgb[pixels].mean() / ref[pixels].mean())
    error = max(relmse(rgb, ref, mask=mask) - noise, 0.0)
    flip = flip_noise_free(image.rgba, reference, args.reference_samples, independent, args.noise_samples, mask=mask)
    return {"model": path.name, "warnings": warnings, "samples": args.samples, "explicit_bounces": bounces,
            "seconds": image.seconds, "mean_ratio": ratio, "relmse": error, "flip": flip,
            "relmse_against_reference": relmse(rgb, ref, mask=mask),
            "flip_against_reference": hdr_flip(image.rgba, reference, mask=mask),
            "meets_targets": abs(ratio - 1.0) <= MEAN_TOLERANCE and error <= RELMSE_TARGET and flip <= FLIP_TARGET}


def print_row(row: dict, width: int) -> None:
    if "refused" in row or "skipped" in row:
        print(f"{row['case']:<{width}} {'refused: ' + row['refused'][:80] if 'refused' in row else row['skipped']}",
              flush=True)
    else:
        print(f"{row['case']:<{width}} {row['model']:<28} {row['mean_ratio']:10.3f} {row['relmse']:8.4f} "
              f"{row['flip']:6.3f}  {'met' if row['meets_targets'] else 'missed'}", flush=True)


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """The options both target benches take."""
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--samples", type=int, default=256, help="RPNN samples per pixel")
    parser.add_argument("--reference-samples", type=int, default=1024)
    parser.add_argument("--noise-samples", type=int, default=64,
                        help="samples of the independent path-traced image that measures the reference's noise")
    parser.add_argument("--model", type=Path, help="model file (default: the shipped one each scene needs)")
    parser.add_argument("--references-only", action="store_true",
                        help="make (or keep) the references and stop: a long run in two parts")
    parser.add_argument("--threads", type=int, default=2)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench-out/generalization"))
    parser.add_argument("--clouds", type=int, default=2, help="held-out clouds, each over every case")
    add_common_arguments(parser)
    args = parser.parse_args(argv)
    set_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    print(f"{'case':<36} {'model':<28} {'mean ratio':>10} {'relMSE':>8} {'FLIP':>6}  targets", flush=True)
    for index in range(args.clouds):
        for albedo, phase, size_mfp in CASES:
            row = measure_case(args, index, albedo, phase, size_mfp)
            rows.append(row)
            print_row(row, 36)
    met = sum(bool(r.get("meets_targets")) for r in rows)
    print(f"targets met in {met} of {len(rows)} cases", flush=True)
    with atomic_path(args.out / "generalization.json") as tmp:
        tmp.write_text(json.dumps({"cases": rows, "targets": TARGETS}, indent=1) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
