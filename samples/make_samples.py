"""Regenerate the bundled sample clouds and their scene files.

    .venv/bin/python samples/make_samples.py

Writes, from the generators of rpnn.volume.generators (128^3, voxel size 1/32 so a
cloud spans 4 units), samples/clouds/cumulus.vdb with samples/scenes/cumulus.json and
samples/clouds/congestus.vdb with samples/scenes/congestus.json (the `make demo`
scene), both with the sun from the upper right and a blue sky, and the benchmark
scenes of `rpnn bench chart` in samples/bench/ (rpnn.bench.scenes).
"""

import json
import math
from pathlib import Path

import numpy as np

from rpnn.bench.scenes import write_benchmark_scenes
from rpnn.volume.generators import GENERATORS
from rpnn.volume.vdb import write_float_grid

HERE = Path(__file__).parent
RESOLUTION = 128
VOXEL = 4.0 / RESOLUTION

# name -> (generator, seed, its parameters, Principled Volume density, camera distance, height and tilt in degrees)
SAMPLES = {
    "cumulus": ("cumulus", 7, {}, 12.0, 8.0, -0.2, 93.0),
    # A cumulus congestus: taller and more ragged than the cumulus, filling the frame.
    "congestus": ("towering", 3, {"height": 1.45, "width": 0.3, "blobs": 24, "billows": 4, "taper": 0.35,
                                  "noise_amplitude": 0.3, "edge_softness": 0.06}, 12.0, 7.0, -0.3, 92.0),
}


def write_sample(name: str) -> Path:
    generator, seed, parameters, density, camera_distance, camera_z, tilt_degrees = SAMPLES[name]
    values = GENERATORS[generator].make(RESOLUTION, seed, **parameters)
    vdb = HERE / "clouds" / f"{name}.vdb"
    write_float_grid(vdb, "density", values, voxel_size=VOXEL)
    # The grid's voxel (i, j, k) sits at object position VOXEL * (i, j, k); the object
    # is moved so the cloud is centred on the origin.
    offset = -0.5 * VOXEL * (RESOLUTION - 1)
    object_to_world = [[1, 0, 0, offset], [0, 1, 0, offset], [0, 0, 1, offset], [0, 0, 0, 1]]
    index_to_world = [[VOXEL, 0, 0, offset], [0, VOXEL, 0, offset], [0, 0, VOXEL, offset], [0, 0, 0, 1]]
    # Camera in front (-Y), looking slightly up at the cloud.
    tilt = math.radians(tilt_degrees)
    c, s = math.cos(tilt), math.sin(tilt)
    camera_to_world = [[1, 0, 0, 0], [0, c, -s, -camera_distance], [0, s, c, camera_z], [0, 0, 0, 1]]
    sun_travel = np.array([-0.75, 0.35, -0.55])
    sun_travel /= np.linalg.norm(sun_travel)
    scene = {
        "format": "rpnn-scene",
        "version": 1,
        "volumes": [{
            "name": name,
            "vdb": f"../clouds/{name}.vdb",
            "grid": "density",
            "index_to_world": index_to_world,
            "object_to_world": object_to_world,
            "density": density,
            "space": "object",
            "albedo": [0.99, 0.99, 0.99],
            "phase": {"type": "henyey_greenstein", "g": 0.857},
        }],
        "suns": [{"direction": sun_travel.round(6).tolist(), "irradiance": [3.0, 2.9, 2.7],
                  "angle": math.radians(0.526)}],
        "sky": {"radiance": [0.12, 0.18, 0.3]},
        "camera": {"projection": "perspective", "camera_to_world": camera_to_world, "focal_length_mm": 50.0,
                   "sensor_width_mm": 36.0, "sensor_height_mm": 24.0, "sensor_fit": "auto", "shift": [0.0, 0.0],
                   "resolution": [256, 192], "pixel_aspect": [1.0, 1.0]},
        "render": {"method": "path_trace", "samples": 32, "seed": 0, "max_bounces": 256},
    }
    (HERE / "scenes" / f"{name}.json").write_text(json.dumps(scene, indent=2) + "\n")
    print(f"wrote {vdb} ({vdb.stat().st_size / 1e6:.1f} MB) and samples/scenes/{name}.json")
    return vdb


def main() -> None:
    for name in SAMPLES:
        write_sample(name)
    bench = write_benchmark_scenes(HERE / "bench")
    print(f"wrote {len(bench)} benchmark scenes to {HERE / 'bench'}")


if __name__ == "__main__":
    main()
