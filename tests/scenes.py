"""Small scenes for tests: VDB grids written on the fly and scene-file dictionaries."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from rpnn.volume.vdb import write_float_grid


def box_matrix(size: float, n: int, center=(0.0, 0.0, 0.0)) -> list[list[float]]:
    """Index-to-world matrix for an n^3 grid whose voxel centres span a cube of edge
    `size` * (n - 1) / n around `center` (voxel size size / n)."""
    h = size / n
    offset = np.asarray(center) - 0.5 * size + 0.5 * h
    return [[h, 0, 0, offset[0]], [0, h, 0, offset[1]], [0, 0, h, offset[2]], [0, 0, 0, 1]]


def write_grid(folder: Path, values: np.ndarray, name: str = "grid.vdb") -> Path:
    path = Path(folder) / name
    write_float_grid(path, "density", values)
    return path


def scene_dict(vdb: str, index_to_world, *, density=1.0, albedo=(0.9, 0.9, 0.9), phase=None, suns=(),
               sky=(0.0, 0.0, 0.0), camera=None, samples=16, max_bounces=64, space="world",
               object_to_world=None) -> dict:
    camera = camera or perspective_camera((0.0, -4.0, 0.0), resolution=(16, 16))
    volume = {"name": "cloud", "vdb": vdb, "grid": "density", "index_to_world": index_to_world,
              "object_to_world": object_to_world or index_to_world,
              "density": density, "space": space, "albedo": list(albedo),
              "phase": phase or {"type": "henyey_greenstein", "g": 0.0}}
    return {"format": "rpnn-scene", "version": 1, "volumes": [volume], "suns": list(suns),
            "sky": {"radiance": list(sky)}, "camera": camera,
            "render": {"method": "path_trace", "samples": samples, "seed": 0, "max_bounces": max_bounces}}


def perspective_camera(position, resolution=(16, 16), focal_length_mm=50.0) -> dict:
    """A camera at `position` on the -Y side looking along +Y (Blender: rotation X 90 deg)."""
    x, y, z = position
    return {"projection": "perspective", "resolution": list(resolution), "focal_length_mm": focal_length_mm,
            "camera_to_world": [[1, 0, 0, x], [0, 0, -1, y], [0, 1, 0, z], [0, 0, 0, 1]]}


def orthographic_camera_down(position, scale, resolution=(4, 4)) -> dict:
    """An orthographic camera at `position` looking straight down (-Z)."""
    x, y, z = position
    return {"projection": "orthographic", "resolution": list(resolution), "ortho_scale": scale,
            "camera_to_world": [[1, 0, 0, x], [0, 1, 0, y], [0, 0, 1, z], [0, 0, 0, 1]]}


def write_scene(folder: Path, scene: dict, name: str = "scene.json") -> Path:
    path = Path(folder) / name
    path.write_text(json.dumps(scene))
    return path


def set_at(data, path: list, value) -> None:
    """Set the field at `path` (keys and list indices) of nested JSON data in place."""
    for key in path[:-1]:
        data = data[key]
    data[path[-1]] = value


def with_value(scene: dict, path: list, value) -> dict:
    """A deep copy of `scene` with the field at `path` set to `value`."""
    scene = json.loads(json.dumps(scene))
    set_at(scene, path, value)
    return scene


def make_odd(path: Path, kind: str) -> None:
    """Make `path` a folder, a FIFO or a symlink loop; 'missing' leaves it absent."""
    if kind == "folder":
        path.mkdir()
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "loop":
        partner = path.with_name(path.name + ".loop")
        path.symlink_to(partner)
        partner.symlink_to(path)
