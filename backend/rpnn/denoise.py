"""Denoise a render with Intel Open Image Denoise (the `pyoidn` binding), as Cycles does.

The RGB is filtered in HDR mode; alpha is kept as rendered. The only guide is an
albedo image, alpha x the medium's single-scattering albedo (what a first-collision
albedo AOV averages to for one homogeneous-albedo medium); volumes have no surface
normal, so no normal guide. docs/denoise.md gives the measurements behind this.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .errors import RpnnError
from .scene.format import SceneFile

DENOISERS = ("off", "oidn")
GUIDES = ("none", "albedo")
MIN_SIZE = 2  # OIDN filters images of any size; a 1-pixel side leaves it no neighbourhood to filter over


def albedo_guide(rgba: np.ndarray, albedo: Sequence[float]) -> np.ndarray:
    """The (H, W, 3) albedo guide of a render of a medium of single-scattering `albedo`:
    alpha (how much of the pixel the volume covers) x that albedo."""
    alpha = np.clip(np.asarray(rgba, dtype=np.float32)[..., 3:4], 0.0, 1.0)
    return np.ascontiguousarray(alpha * np.asarray(albedo, dtype=np.float32).reshape(1, 1, 3))


def denoise_rgba(rgba: np.ndarray, albedo: np.ndarray | None = None) -> np.ndarray:
    """The (H, W, 4) render with its RGB denoised by OIDN (HDR, high quality), guided by an
    optional (H, W, 3) `albedo` image in [0, 1]; alpha unchanged."""
    rgba = np.asarray(rgba, dtype=np.float32)
    if rgba.ndim != 3 or rgba.shape[2] != 4:
        raise ValueError(f"expected an (H, W, 4) image, got {rgba.shape}")
    height, width = rgba.shape[:2]
    if min(height, width) < MIN_SIZE:
        raise RpnnError(f"a {width}x{height} image is too small to denoise",
                        f"render at least {MIN_SIZE}x{MIN_SIZE} pixels, or use --denoise off")
    color = rgba[..., :3]
    if not np.isfinite(color).all() or (color < 0).any():
        raise RpnnError("the render has negative or non-finite colours, which OIDN cannot filter",
                        "report this as a renderer bug; render with --denoise off meanwhile")
    try:
        from pyoidn.denoise import denoise
    except ImportError as exc:
        raise RpnnError(f"the OIDN binding is not installed ({exc})",
                        "install the backend's requirements (pip install -r requirements.txt), or use --denoise off") \
            from exc
    guide = None if albedo is None else np.ascontiguousarray(np.clip(albedo, 0.0, 1.0), dtype=np.float32)
    filtered = denoise(np.ascontiguousarray(color), albedo=guide, hdr=True, quality="high")
    out = rgba.copy()
    out[..., :3] = np.maximum(filtered, 0.0)  # OIDN's network can undershoot by a hair; radiance is >= 0
    return out


def scene_albedo(scene_file: SceneFile) -> np.ndarray:
    """The guide's albedo for a scene: its volumes' single-scattering albedo (their mean where
    several differ: the guide then only marks where the volumes are), clipped to [0, 1]."""
    return np.clip(np.mean([v.albedo for v in scene_file.volumes], axis=0), 0.0, 1.0)


def denoise_scene_render(rgba: np.ndarray, scene_file: SceneFile) -> tuple[np.ndarray, dict]:
    """A render of `scene_file` denoised with the albedo
    guide, and the record of how: denoiser, library version, guide, seconds."""
    import importlib.metadata
    import time

    started = time.perf_counter()
    denoised = denoise_rgba(rgba, albedo_guide(rgba, scene_albedo(scene_file)))
    return denoised, {"denoiser": "oidn", "pyoidn": importlib.metadata.version("pyoidn"), "guide": "albedo",
                      "hdr": True, "seconds": round(time.perf_counter() - started, 3)}
