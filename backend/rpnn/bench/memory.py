"""Peak memory of loading a large grid: `python -m rpnn.bench.memory 512`.

Writes an n^3 VDB whose active box is the whole n^3 block (outside the timed process), then, in a fresh
process, loads it as a medium (dense grid, majorant grid, mip pyramid), renders a
tiny image and prints the process's peak resident memory.
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from ..process import use_kernel_cache_of_these_sources


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _write_cloud(path: Path, n: int) -> None:
    from ..volume.vdb import write_float_grid

    axis = np.linspace(-1.0, 1.0, n, dtype=np.float32)
    values = np.empty((n, n, n), np.float32)
    for i, x in enumerate(axis):  # slice by slice: the writer itself stays small
        values[i] = np.clip(1.8 - np.sqrt(x * x + axis[:, None] ** 2 + axis[None, :] ** 2), 0.0, 1.0) * 2.0
    write_float_grid(path, "density", values, voxel_size=2.0 / n)


def _load_and_render(path: Path) -> dict:
    from ..render import render_path_traced
    from ..scene.format import parse_scene
    from ..scene.build import build_render_scene

    scene = parse_scene({
        "format": "rpnn-scene", "version": 1,
        "volumes": [{"vdb": str(path), "index_to_world": np.eye(4).tolist(), "density": 0.05, "space": "world",
                     "albedo": [0.9, 0.9, 0.9]}],
        "suns": [{"direction": [0, 0, -1], "irradiance": [1, 1, 1]}],
        "camera": {"projection": "orthographic", "ortho_scale": 600.0, "resolution": [16, 16],
                   "camera_to_world": [[1, 0, 0, 250], [0, 1, 0, 250], [0, 0, 1, 1000], [0, 0, 0, 1]]},
    })
    render_scene = build_render_scene(scene)
    render_scene.media[0].mip_pyramid(8)
    result = render_path_traced(render_scene, 1, 0, 8)
    return {"voxels": int(render_scene.media[0].values.numel()), "alpha_mean": float(result.rgba[..., 3].mean()),
            "peak_rss_mb": _peak_rss_mb()}


def measure(n: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "big.vdb"
        subprocess.run([sys.executable, "-m", "rpnn.bench.memory", "--write", str(n), str(path)], check=True)
        out = subprocess.run([sys.executable, "-m", "rpnn.bench.memory", "--load", str(path)], check=True,
                             capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    use_kernel_cache_of_these_sources()  # a process of its own, not started through rpnn.cli
    if sys.argv[1] == "--write":
        _write_cloud(Path(sys.argv[3]), int(sys.argv[2]))
    elif sys.argv[1] == "--load":
        print(json.dumps(_load_and_render(Path(sys.argv[2]))))
    else:
        print(json.dumps(measure(int(sys.argv[1]))))
