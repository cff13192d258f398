"""Regenerate the bundled sample cloud and its scene file.

    .venv/bin/python samples/make_samples.py

Writes samples/clouds/cumulus.vdb (128^3, voxel size 1/32 so the cloud spans 4
units) and samples/scenes/cumulus.json (sun from the upper right, blue sky), and
the benchmark scenes of `rpnn bench chart` in samples/bench/ (rpnn.bench.scenes).
"""

import json
import math
from pathlib import Path

import numpy as np

from rpnn.bench.scenes import write_benchmark_scenes
from rpnn.volume.procedural import CloudShape, cumulus
from rpnn.volume.vdb import write_float_grid

HERE = Path(__file__).parent
RESOLUTION = 128
VOXEL = 4.0 / RESOLUTION


def main() -> None:
    density = cumulus(CloudShape(resolution=RESOLUTION), seed=7)
    vdb = HERE / "clouds" / "cumulus.vdb"
    write_float_grid(vdb, "density", density, voxel_size=VOXEL)
    # The grid's voxel (i, j, k) sits at object position VOXEL * (i, j, k); the object
    # is moved so the cloud is centred on the origin.
    offset = -0.5 * VOXEL * (RESOLUTION - 1)
    object_to_world = [[1, 0, 0, offset], [0, 1, 0, offset], [0, 0, 1, offset], [0, 0, 0, 1]]
    index_to_world = [[VOXEL, 0, 0, offset], [0, VOXEL, 0, offset], [0, 0, VOXEL, offset], [0, 0, 0, 1]]
    # Camera 8 units in front (-Y), looking slightly up at the cloud.
    tilt = math.radians(93.0)
    c, s = math.cos(tilt), math.sin(tilt)
    camera_to_world = [[1, 0, 0, 0], [0, c, -s, -8.0], [0, s, c, -0.2], [0, 0, 0, 1]]
    sun_travel = np.array([-0.75, 0.35, -0.55])
    sun_travel /= np.linalg.norm(sun_travel)
    scene = {
        "format": "rpnn-scene",
        "version": 1,
        "volumes": [{
            "name": "cumulus",
            "vdb": "../clouds/cumulus.vdb",
            "grid": "density",
            "index_to_world": index_to_world,
            "object_to_world": object_to_world,
            "density": 12.0,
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
    (HERE / "scenes" / "cumulus.json").write_text(json.dumps(scene, indent=2) + "\n")
    print(f"wrote {vdb} ({vdb.stat().st_size / 1e6:.1f} MB) and the scene file")
    bench = write_benchmark_scenes(HERE / "bench")
    print(f"wrote {len(bench)} benchmark scenes to {HERE / 'bench'}")


if __name__ == "__main__":
    main()
