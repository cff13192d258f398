"""The RPNN under a sky: the targets of issue 23 (docs/sky.md, "Targets").

Held-out validation clouds (rpnn.bench.generalization.case_scene: HG g = 0.857, at
albedo 1.0 and 0.9 and 30 and 300 mean free paths) at 128², each under six lightings:
a uniform blue sky (0.3, 0.4, 0.6) without a sun and with the cloud's own sun
(3 W/m²); Blender 5.0's multiple-scattering Sky Texture (samples/skies, baked by
samples/make_sky_maps.py) with its sun disc in the map and no sun lamp, or with the
disc off and a sun lamp that carries the disc's irradiance from its direction; the
project's painted HDRI (rpnn.environment.painted_sky) alone and with a 3 W/m² lamp
from its painted sun. Each map is turned about +Z so that its sun has the azimuth of
the cloud's own sun. Per case a converged path-traced reference (as
rpnn.bench.generalization; max_bounces 16384) and the RPNN at the renderer's defaults
(the shipped model the scene needs, or --model). Measured over the cloud's pixels
(reference alpha > 0.5; the sky seen around the cloud is the same map in both images
and would dilute every error): mean ratio, relMSE and HDR-FLIP, the last two with the
reference's noise removed, and whether the targets (mean within 3%, relMSE <= 0.01,
FLIP <= 0.05) hold. Refusals are reported with their reason. Printed and written to
OUT/sky_targets.json; references are kept in OUT and reused. Run:
`python -m rpnn.bench.sky_targets --out bench-out/sky_targets`.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..environment import LUMINANCE, painted_sky
from ..errors import RpnnError
from ..image_io import read_exr, write_exr
from ..process import set_threads
from ..scene.build import build_render_scene
from ..scene.format import parse_scene
from .common import name_list
from .generalization import (HG, MAX_BOUNCES, TARGETS, add_common_arguments, case_references, case_scene,
                             print_row, reference_relmse_noise, rpnn_row)

SKIES = Path(__file__).resolve().parents[3] / "samples" / "skies"
SKY_TEXTURE_DISC, SKY_TEXTURE_NO_DISC = "sky_texture_disc.exr", "sky_texture_no_disc.exr"
PAINTED = "painted_sky.exr"
PAINTED_WIDTH = 64  # painted_sky's sun carries 0.46 W/m² at every width
UNIFORM_SKY = [0.3, 0.4, 0.6]
LAMP_IRRADIANCE = [3.0, 3.0, 3.0]  # the validation clouds' sun, and the lamp beside the painted HDRI
PHASE = {"type": HG, "g": 0.857}
LIGHTINGS = ["uniform_sky", "uniform_sky_sun", "sky_texture_disc", "sky_texture_sun", "hdri", "hdri_sun"]
CLOUD_ALPHA = 0.5  # reference alpha above it: the cloud's body, where less than half is sky seen through it


def _pixel_directions(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Map-space direction of every pixel centre (H, W, 3) and every pixel's exact solid
    angle (H,), in the Environment Texture convention of rpnn.environment."""
    theta = (np.arange(height) + 0.5) * math.pi / height
    phi = math.pi - 2.0 * math.pi * (np.arange(width) + 0.5) / width
    directions = np.stack(np.broadcast_arrays(np.sin(theta)[:, None] * np.cos(phi)[None],
                                              np.sin(theta)[:, None] * np.sin(phi)[None],
                                              np.cos(theta)[:, None]), -1)
    solid_angle = 2.0 * math.pi / width * 2.0 * np.sin(theta) * math.sin(math.pi / (2.0 * height))
    return directions, solid_angle


def sun_of_maps(with_sun: np.ndarray, without_sun: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The sun one map holds more than the other: its map-space direction toward the sun
    (luminance-weighted mean of the differing pixels' centres) and its RGB irradiance
    (the difference integrated over the sphere), as the path tracer sees the map."""
    difference = np.maximum(with_sun[..., :3].astype(np.float64) - without_sun[..., :3].astype(np.float64), 0.0)
    directions, solid_angle = _pixel_directions(*difference.shape[:2])
    power = difference * solid_angle[:, None, None]
    if not power.any():
        raise RpnnError("the two Sky Texture maps are equal: there is no sun disc to turn into a lamp",
                        "bake them again with samples/make_sky_maps.py")
    toward = np.einsum("hw,hwc->c", power @ LUMINANCE, directions)
    return toward / np.linalg.norm(toward), power.sum(axis=(0, 1))


def _rotated(toward_in_map: np.ndarray, rotation: float) -> np.ndarray:
    """World direction of a map-space one: the map is looked up at Rz(rotation) d."""
    c, s = math.cos(rotation), math.sin(rotation)
    x, y, z = toward_in_map
    return np.array([c * x + s * y, -s * x + c * y, z])


def _rotation_to(toward_in_map: np.ndarray, toward_sun: np.ndarray) -> float:
    """The map's rotation that puts its sun at the azimuth of `toward_sun`, in [-π, π]."""
    angle = math.atan2(toward_in_map[1], toward_in_map[0]) - math.atan2(toward_sun[1], toward_sun[0])
    return math.remainder(angle, 2.0 * math.pi)


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class Skies:
    """The maps of the lighting cases: the committed Sky Texture pair and the painted
    HDRI written into OUT, with their suns."""

    def __init__(self, folder: Path, out: Path):
        disc, no_disc = folder / SKY_TEXTURE_DISC, folder / SKY_TEXTURE_NO_DISC
        for path in (disc, no_disc):
            if not path.is_file():
                raise RpnnError(f"the Sky Texture map '{path}' is missing",
                                "run `.venv/bin/python samples/make_sky_maps.py` or pass --skies")
        self.disc, self.no_disc = disc.resolve(), no_disc.resolve()
        self.sky_texture_sun, self.sky_texture_irradiance = sun_of_maps(read_exr(disc), read_exr(no_disc))
        pixels = painted_sky(PAINTED_WIDTH)
        self.painted = (out / PAINTED).resolve()
        write_exr(self.painted, np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,))], -1))
        row, column = np.unravel_index(np.argmax(pixels @ LUMINANCE), pixels.shape[:2])
        self.painted_sun = _pixel_directions(*pixels.shape[:2])[0][row, column]
        self.digests = {str(p): _digest(p) for p in (self.disc, self.no_disc, self.painted)}

    def light(self, data: dict, lighting: str) -> None:
        """Set `data`'s sky and suns for `lighting`; the case's own sun gives the azimuth."""
        own_sun = data["suns"][0]
        toward_sun = -np.asarray(own_sun["direction"], dtype=np.float64)
        data["version"] = 2
        if lighting.startswith("uniform_sky"):
            data["sky"] = {"radiance": list(UNIFORM_SKY)}
            data["suns"] = [own_sun] if lighting == "uniform_sky_sun" else []
            return
        if lighting.startswith("sky_texture"):
            toward_in_map, irradiance = self.sky_texture_sun, self.sky_texture_irradiance
            path = self.disc if lighting == "sky_texture_disc" else self.no_disc
        else:
            toward_in_map, irradiance, path = self.painted_sun, np.array(LAMP_IRRADIANCE), self.painted
        rotation = _rotation_to(toward_in_map, toward_sun)
        data["sky"] = {"map": str(path), "strength": 1.0, "rotation": rotation}
        lamp = {"direction": (-_rotated(toward_in_map, rotation)).tolist(), "irradiance": irradiance.tolist(),
                "angle": 0.0}
        data["suns"] = [lamp] if lighting.endswith("_sun") else []


def measure_case(args: argparse.Namespace, skies: Skies, index: int, albedo: float, size_mfp: float,
                 lighting: str) -> dict:
    name = f"held_out_{index}_a{albedo:g}_{size_mfp:g}mfp_{lighting}"
    data = case_scene(index, args.out, args.resolution, albedo, PHASE, size_mfp)
    skies.light(data, lighting)
    scene_file = parse_scene(data)
    scene = build_render_scene(scene_file)
    row = {"case": name, "cloud": index, "albedo": albedo, "size_mfp": size_mfp, "lighting": lighting,
           "sky": data["sky"], "suns": data["suns"]}
    key = {"scene": data, "bounces": MAX_BOUNCES, "map": skies.digests.get(data["sky"].get("map"))}
    reference, seconds, independent = case_references(args, scene, key, name)
    cloud = reference[..., 3] > CLOUD_ALPHA
    row.update(reference_seconds=seconds, cloud_pixels=int(cloud.sum()),
               reference_cloud_mean=reference[..., :3][cloud].astype(np.float64).mean(axis=0).tolist())
    if not cloud.any():
        return {**row, "refused": f"no pixel of the reference has alpha above {CLOUD_ALPHA}: nothing to measure"}
    noise = reference_relmse_noise(args, reference, independent, mask=cloud)
    row["reference_relmse_noise"] = noise
    return {**row, **rpnn_row(args, scene_file, scene, name, reference, independent, noise, mask=cloud)}


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",")]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench-out/sky_targets"))
    parser.add_argument("--clouds", type=int, default=1, help="held-out clouds, each over every case")
    add_common_arguments(parser)
    parser.add_argument("--albedos", type=_floats, default=[1.0, 0.9])
    parser.add_argument("--sizes", type=_floats, default=[30.0, 300.0], help="cloud sizes in mean free paths")
    parser.add_argument("--skies", type=Path, default=SKIES, help="folder of the baked Sky Texture maps")
    parser.add_argument("--lightings", type=name_list(LIGHTINGS, "lighting"), default=LIGHTINGS,
                        help="comma-separated lighting cases (default: all six)")
    args = parser.parse_args(argv)
    set_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    skies = Skies(args.skies, args.out)
    rows = []
    print(f"Sky Texture sun: toward {np.round(skies.sky_texture_sun, 4).tolist()} in the map, irradiance "
          f"{np.round(skies.sky_texture_irradiance, 2).tolist()} W/m²", flush=True)
    print(f"{'case':<44} {'model':<28} {'mean ratio':>10} {'relMSE':>8} {'FLIP':>6}  targets", flush=True)
    for index in range(args.clouds):
        for albedo in args.albedos:
            for size_mfp in args.sizes:
                for lighting in args.lightings:
                    row = measure_case(args, skies, index, albedo, size_mfp, lighting)
                    rows.append(row)
                    print_row(row, 44)
    met = sum(bool(r.get("meets_targets")) for r in rows)
    print(f"targets met in {met} of {len(rows)} cases", flush=True)
    with atomic_path(args.out / "sky_targets.json") as tmp:
        tmp.write_text(json.dumps({
            "cases": rows, "cloud_alpha": CLOUD_ALPHA,
            "sky_texture_sun": {"toward_in_map": skies.sky_texture_sun.tolist(),
                                "irradiance": skies.sky_texture_irradiance.tolist()},
            "targets": TARGETS}, indent=1) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
