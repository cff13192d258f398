"""Denoise a render with Intel Open Image Denoise (the `pyoidn` binding), as Cycles does.

The RGB is filtered in HDR mode; alpha is kept as rendered. The guides are the ones
Cycles writes for a volume: an albedo image, coverage x the medium's single-scattering
albedo (what a first-collision albedo pass averages to for one homogeneous-albedo
medium), and a normal image, the camera-space view direction (0, 0, -1) x coverage. The
coverage is the render's alpha, a Monte Carlo estimate, so it is denoised first and the
colour filtered with clean guides, as Blender's "Accurate" prefilter does (one prefilter
serves both guides: both are the coverage scaled). docs/denoise.md gives the measurements.
"""

from __future__ import annotations

import threading
from typing import Sequence

import numpy as np

from .errors import RpnnError
from .scene.format import SceneFile

GUIDE = "albedo+normal, prefiltered"  # what the record says the colour was filtered with
MIN_SIZE = 2  # OIDN filters images of any size; a 1-pixel side leaves it no neighbourhood to filter over
_VIEW_DIRECTION = np.array([0.0, 0.0, -1.0], dtype=np.float32)  # camera space, as Cycles' volume normal pass

_device = None
_device_lock = threading.Lock()


def prefiltered_coverage(rgba: np.ndarray) -> np.ndarray:
    """The (H, W, 1) coverage of each pixel by the volume: the render's alpha with its
    Monte Carlo noise removed by OIDN's albedo prefilter, in [0, 1]."""
    alpha = np.clip(np.asarray(rgba, dtype=np.float32)[..., 3:4], 0.0, 1.0)
    return np.clip(_oidn({"albedo": np.repeat(alpha, 3, axis=2)})[..., :1], 0.0, 1.0)


def albedo_guide(coverage: np.ndarray, albedo: Sequence[float]) -> np.ndarray:
    """The (H, W, 3) albedo guide of a medium of single-scattering `albedo` over an
    (H, W, 1) `coverage` (how much of each pixel the volume covers)."""
    return np.ascontiguousarray(coverage * np.asarray(albedo, dtype=np.float32).reshape(1, 1, 3))


def normal_guide(coverage: np.ndarray) -> np.ndarray:
    """The (H, W, 3) normal guide: Cycles' normal pass for a volume, the camera-space view
    direction at every scattering, averaged over the pixel (coverage x (0, 0, -1))."""
    return np.ascontiguousarray(coverage * _VIEW_DIRECTION.reshape(1, 1, 3))


def _oidn(inputs: dict[str, np.ndarray], clean_aux: bool = False, hdr: bool = False) -> np.ndarray:
    """One run of OIDN's RT filter at high quality on `inputs` (color, albedo, normal: any
    of them; a lone albedo or normal is that guide's own prefilter)."""
    import pyoidn

    global _device
    with _device_lock:
        if _device is None:
            device = pyoidn.Device()
            device.commit()
            _device = device
        images = {name: np.ascontiguousarray(image, dtype=np.float32) for name, image in inputs.items()}
        output = np.empty_like(next(iter(images.values())))
        flt = pyoidn.Filter(_device, pyoidn.OIDN_FILTER_TYPE_RT)
        try:
            for name, image in images.items():
                flt.set_image(name, image, pyoidn.OIDN_FORMAT_FLOAT3)
            flt.set_image(pyoidn.OIDN_IMAGE_OUTPUT, output, pyoidn.OIDN_FORMAT_FLOAT3)
            if "color" in images:
                flt.set_bool("hdr", hdr)
                flt.set_bool("cleanAux", clean_aux)
            flt.set_quality(pyoidn.OIDN_QUALITY_HIGH)
            flt.commit()
            flt.execute()
            error = _device.get_error()
        finally:
            flt.release()
    if error:
        raise RpnnError(f"OIDN failed: {error}", "render with --denoise off, and report the message")
    return output


def denoise_rgba(rgba: np.ndarray, albedo: Sequence[float] | None = None) -> np.ndarray:
    """The (H, W, 4) render with its RGB denoised by OIDN (HDR, high quality), alpha
    unchanged; with a medium `albedo`, guided by the albedo and normal guides of its
    prefiltered coverage, else from the colour alone."""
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
        import pyoidn  # noqa: F401
    except ImportError as exc:
        raise RpnnError(f"the OIDN binding is not installed ({exc})",
                        "install the backend's requirements (pip install -r requirements.txt), or use --denoise off") \
            from exc
    inputs = {"color": color}
    if albedo is not None:
        coverage = prefiltered_coverage(rgba)
        inputs.update(albedo=albedo_guide(coverage, np.clip(albedo, 0.0, 1.0)), normal=normal_guide(coverage))
    filtered = _oidn(inputs, clean_aux=len(inputs) > 1, hdr=True)
    out = rgba.copy()
    out[..., :3] = np.maximum(filtered, 0.0)  # OIDN's network can undershoot by a hair; radiance is >= 0
    return out


def scene_albedo(scene_file: SceneFile) -> np.ndarray:
    """The guide's albedo for a scene: its volumes' single-scattering albedo (their mean where
    several differ: the guide then only marks where the volumes are), clipped to [0, 1]."""
    return np.clip(np.mean([v.albedo for v in scene_file.volumes], axis=0), 0.0, 1.0)


def denoise_for_scene(rgba: np.ndarray, scene_file: SceneFile) -> np.ndarray:
    """A render of `scene_file` denoised with its albedo and normal guides."""
    return denoise_rgba(rgba, scene_albedo(scene_file))


def denoise_scene_render(rgba: np.ndarray, scene_file: SceneFile) -> tuple[np.ndarray, dict]:
    """A render of `scene_file` denoised (denoise_for_scene), and the record of how:
    denoiser, library version, guides, seconds."""
    import importlib.metadata
    import time

    started = time.perf_counter()
    denoised = denoise_for_scene(rgba, scene_file)
    return denoised, {"denoiser": "oidn", "pyoidn": importlib.metadata.version("pyoidn"), "guide": GUIDE,
                      "hdr": True, "seconds": round(time.perf_counter() - started, 3)}
