"""Images: OpenEXR float32 RGBA (what Blender loads), PNG previews; atomic writes.

Every write goes through rpnn.atomic (atomic_path, or a caller's atomic_outputs).
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path

import numpy as np
import OpenEXR

from .atomic import atomic_path, check_input_file
from .errors import RpnnError


def write_exr(path: Path, rgba: np.ndarray, extra: dict[str, np.ndarray] | None = None,
              attributes: dict[str, str] | None = None, *, atomic: bool = True) -> None:
    """Write an (H, W, 4) image as float32 R, G, B, A channels, plus `extra` (H, W)
    channels by name and `attributes` as string header attributes (how it was made).
    Extra names carry no layer prefix ('fallback', not 'rpnn.fallback'): Blender reads
    any layered EXR as a multilayer image, which the compositor and Image Editor treat
    differently; unprefixed extras it ignores.
    atomic=False writes `path` directly: a temporary path from atomic_outputs."""
    rgba = np.asarray(rgba, dtype=np.float32)
    if rgba.ndim != 3 or rgba.shape[2] != 4:
        raise ValueError(f"expected an (H, W, 4) image, got {rgba.shape}")
    channels = {name: np.ascontiguousarray(rgba[..., i]) for i, name in enumerate("RGBA")}
    for name, plane in (extra or {}).items():
        if "." in name or name in channels or np.shape(plane) != rgba.shape[:2]:
            raise ValueError(f"extra channel '{name}' must be a new unprefixed name of shape {rgba.shape[:2]}")
        channels[name] = np.ascontiguousarray(plane, dtype=np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for name, value in (attributes or {}).items():
        if name in header or not isinstance(value, str):
            raise ValueError(f"attribute '{name}' must be a new name with a string value")
        header[name] = value
    if not atomic:
        with OpenEXR.File(header, channels) as exr:
            exr.write(os.fspath(path))
        return
    with atomic_path(path) as tmp:
        write_exr(tmp, rgba, extra, attributes, atomic=False)


def _read_channels(path: Path) -> dict[str, np.ndarray]:
    """Every channel of an EXR as (H, W) float32 arrays, with clear errors for a
    missing or unreadable file."""
    path = check_input_file(path, "image")
    try:
        with OpenEXR.File(os.fspath(path), separate_channels=True) as exr:
            return {name: np.asarray(channel.pixels, dtype=np.float32) for name, channel in exr.channels().items()}
    except Exception as exc:
        raise RpnnError(f"image '{path}' is not a readable OpenEXR file ({exc})", "check the file") from exc


def read_exr(path: Path) -> np.ndarray:
    """Read R, G, B (and A, or 1) from an EXR as an (H, W, 4) float32 array."""
    channels = _read_channels(path)
    planes = []
    for name in "RGB":
        key = _find_channel(channels, name)
        if key is None:
            raise RpnnError(f"image '{path}' has no {name} channel (channels: {', '.join(channels)})",
                            "save the render as an RGB or RGBA EXR")
        planes.append(channels[key])
    alpha_key = _find_channel(channels, "A")
    planes.append(channels[alpha_key] if alpha_key else np.ones_like(planes[0]))
    return np.stack(planes, axis=-1)


def read_channel(path: Path, name: str) -> np.ndarray:
    """One (H, W) float32 channel of an EXR by exact name."""
    channels = _read_channels(path)
    if name not in channels:
        raise RpnnError(f"image '{path}' has no '{name}' channel (channels: {', '.join(channels)})",
                        "render it with a method that writes that channel")
    return channels[name]


def _find_channel(channels: dict, name: str) -> str | None:
    """Plain 'R' or a layered name such as 'ViewLayer.Combined.R' (Blender multilayer)."""
    if name in channels:
        return name
    matches = [k for k in channels if k.split(".")[-1] == name]
    return matches[0] if matches else None


def to_srgb8(rgb: np.ndarray) -> np.ndarray:
    """Linear RGB -> 8-bit sRGB (the standard transfer curve, clipped)."""
    x = np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    return np.round(srgb * 255.0).astype(np.uint8)


def write_png(path: Path, rgb8: np.ndarray, *, atomic: bool = True) -> None:
    """Write an (H, W, 3) uint8 image as PNG (no dependency beyond zlib); atomic=False
    as in write_exr."""
    rgb8 = np.ascontiguousarray(rgb8, dtype=np.uint8)
    height, width, _ = rgb8.shape
    raw = b"".join(b"\x00" + rgb8[y].tobytes() for y in range(height))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))
    if not atomic:
        Path(path).write_bytes(png)
        return
    with atomic_path(path) as tmp:
        tmp.write_bytes(png)
