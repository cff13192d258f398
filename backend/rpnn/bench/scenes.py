"""The benchmark scenes of `rpnn bench chart`, one per regime: thin (5 mean free paths),
medium (50), dense (400), backlit, grazing and a hard-edged box, on [-1, 1]^3 with one
sun and a black sky (the RPNN predicts sun light only). samples/make_samples.py bundles
them in samples/bench/.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..volume.generators import GENERATORS
from ..volume.vdb import write_float_grid

GRID = 64
EXTENT = 2.0
CLOUD_SEED = 11


def hard_edged_box(resolution: int) -> np.ndarray:
    """A cube of density 1 with a cylindrical hole along y: sharp faces and a concavity."""
    axis = (np.arange(resolution) + 0.5) / resolution * 2.0 - 1.0
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
    cube = (np.abs(x) < 0.6) & (np.abs(y) < 0.6) & (np.abs(z) < 0.6)
    hole = x ** 2 + z ** 2 < 0.3 ** 2
    return (cube & ~hole).astype(np.float32)


def _direction(elevation_deg: float, azimuth_deg: float) -> list[float]:
    """Unit vector toward the sun: azimuth from +X toward +Y, elevation above the XY plane."""
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    return [math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)]


def max_optical_depth(values: np.ndarray, extinction: float, voxel: float = EXTENT / GRID) -> float:
    """Largest optical depth through the grid along y (the camera's view axis)."""
    return float(values.sum(axis=1).max() * voxel * extinction)


# name -> (grid, cloud size in mean free paths at grid value 1, toward-sun elevation, azimuth)
SCENES = {
    "thin": ("cumulus", 5.0, 45.0, 200.0),
    "medium": ("cumulus", 50.0, 45.0, 200.0),
    "dense": ("cumulus", 400.0, 45.0, 200.0),
    "backlit": ("cumulus", 50.0, 15.0, 64.0),
    "grazing": ("cumulus", 50.0, 3.0, 0.0),
    "box": ("box", 50.0, 45.0, 200.0),
}


def _scene(name: str, vdb: str, size_mfp: float, toward_sun: list[float], resolution: int, note: str) -> dict:
    h = EXTENT / GRID
    matrix = [[h, 0, 0, -1 + 0.5 * h], [0, h, 0, -1 + 0.5 * h], [0, 0, h, -1 + 0.5 * h], [0, 0, 0, 1]]
    return {
        "format": "rpnn-scene", "version": 1,
        "volumes": [{"name": f"{name}: {note}", "vdb": vdb, "grid": "density", "index_to_world": matrix,
                     "object_to_world": matrix, "density": size_mfp / EXTENT, "space": "world",
                     "albedo": [0.99] * 3, "phase": {"type": "henyey_greenstein", "g": 0.857}}],
        "suns": [{"direction": [-c for c in toward_sun], "irradiance": [3.0] * 3, "angle": 0.0}],
        "sky": {"radiance": [0.0, 0.0, 0.0]},
        # Camera on -Y looking at the origin; a 70 mm lens on a 36 mm sensor frames the cloud.
        "camera": {"projection": "perspective", "resolution": [resolution, resolution], "focal_length_mm": 70.0,
                   "sensor_width_mm": 36.0, "sensor_fit": "auto",
                   "camera_to_world": [[1, 0, 0, 0], [0, 0, -1, -3.0], [0, 1, 0, 0], [0, 0, 0, 1]]},
        "render": {"method": "path_trace", "samples": 64, "seed": 0, "max_bounces": 256},
    }


def write_benchmark_scenes(folder: Path, resolution: int = 64) -> list[Path]:
    """Write the grids and one scene file per entry of SCENES into `folder`."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    grids = {"cumulus": GENERATORS["cumulus"].make(GRID, CLOUD_SEED, noise_octaves=4),
             "box": hard_edged_box(GRID)}
    for grid_name, values in grids.items():
        write_float_grid(folder / f"{grid_name}.vdb", "density", values)
    paths = []
    for name, (grid_name, size_mfp, elevation, azimuth) in SCENES.items():
        depth = max_optical_depth(grids[grid_name], size_mfp / EXTENT)
        note = f"{size_mfp:g} mean free paths across, optical depth up to {depth:.0f}"
        data = _scene(name, f"{grid_name}.vdb", size_mfp, _direction(elevation, azimuth), resolution, note)
        path = folder / f"{name}.json"
        path.write_text(json.dumps(data, indent=2) + "\n")
        paths.append(path)
    return paths
