"""Helpers shared by the benchmarks: scene copies at another resolution, equal-error
times, errors with a reference's noise removed, converged references cached on disk."""

from __future__ import annotations

import argparse
import hashlib
import json
import math
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from ..atomic import atomic_path
from ..image_io import read_exr, to_srgb8, write_exr, write_png
from ..render import RenderResult

RESOLVED_FRACTION = 0.25  # errors below this fraction of the reference's noise are not resolved


def name_list(choices: Iterable[str], what: str) -> Callable[[str], list[str]]:
    """An argparse type: comma-separated names from `choices`; an unknown one is refused
    with the choices (argparse's exit 2)."""
    choices = list(choices)

    def parse(text: str) -> list[str]:
        names = text.split(",")
        unknown = [name for name in names if name not in choices]
        if unknown:
            raise argparse.ArgumentTypeError(f"unknown {what} {', '.join(unknown)}: choose from {','.join(choices)}")
        return names
    return parse


def time_to_reach(error: float, times: np.ndarray, errors: np.ndarray) -> float:
    """Time at which an error curve (times, errors) reaches `error`, interpolating log t
    against log e (extrapolating with the end segments)."""
    log_t = np.log(times)
    log_e = np.log(errors)
    order = np.argsort(log_e)
    log_t, log_e = log_t[order], log_e[order]
    target = math.log(error)
    if target <= log_e[0]:
        i = 0
    elif target >= log_e[-1]:
        i = len(log_e) - 2
    else:
        i = int(np.searchsorted(log_e, target)) - 1
    slope = (log_t[i + 1] - log_t[i]) / (log_e[i + 1] - log_e[i])
    return float(math.exp(log_t[i] + slope * (target - log_e[i])))


def reference_noise(pt_rows: list[dict], reference_samples: int) -> float:
    """The relMSE a path-traced reference of `reference_samples` spp adds to every error
    measured against it, from path-tracer rungs measured against it: a rung's relMSE
    is c / spp (its own noise) + c / reference_samples (the reference's), with c the
    per-sample variance both share, so c = relMSE x spp x N / (N + spp)."""
    n = reference_samples
    return float(np.mean([r["relmse"] * r["spp"] * n / (n + r["spp"]) for r in pt_rows])) / n


def error_without_reference_noise(relmse: float, reference_noise: float) -> tuple[float, bool]:
    """An image's relMSE against the noise-free image, from its relMSE against a noisy
    reference (the two add: the image's own error and the reference's noise), and
    whether it is resolved. An error below RESOLVED_FRACTION of the reference's noise
    cannot be told from that noise's estimate, so it is held there: the speed-up then
    computed from it is a lower bound."""
    floor = RESOLVED_FRACTION * reference_noise
    error = relmse - reference_noise
    return (error, True) if error >= floor else (floor, False)


def scene_copy(scene_path: Path, width: int | None, folder: Path, name: str = "scene.json") -> Path:
    """A copy of a scene file in `folder` with absolute VDB paths, optionally at another
    width (the height keeps the aspect)."""
    data = json.loads(scene_path.read_text())
    for volume in data["volumes"]:
        vdb = Path(volume["vdb"])
        volume["vdb"] = str(vdb if vdb.is_absolute() else (scene_path.parent / vdb).resolve())
    if width is not None:
        w, h = data["camera"]["resolution"]
        data["camera"]["resolution"] = [width, max(1, round(h * width / w))]
    path = folder / name
    path.write_text(json.dumps(data))
    return path


def converged_rung(series: list[dict], metric: str, tolerance: float = 1.1) -> dict:
    """The first rung whose error is within `tolerance` of the series' lowest: where
    more samples stop paying off."""
    floor = min(r[metric] for r in series)
    return next(r for r in series if r[metric] <= tolerance * floor)


def cached_reference(key: object, samples: int,
                     render: Callable[[int, tuple[np.ndarray, int] | None], RenderResult], out: Path,
                     name: str, preview: bool = True) -> tuple[np.ndarray, float | None]:
    """A converged reference of `samples` spp and the seconds spent rendering it, kept
    in OUT as NAME_reference_KEY_Nspp.exr (+ .seconds). KEY hashes `key`: everything
    but the sample count that determines the image, as JSON data (scene, seed, bounce
    limit). Converged references take minutes to hours, so benchmarks rerun against
    kept ones, and asking for more samples than a kept reference has continues the
    largest one: render(samples, (image, its samples)) traces only the missing samples
    (rpnn.render.render_path_traced's `previous`). The time is None when a reference
    it builds on was kept without one. `preview` writes NAME_reference.png of a new one."""
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    stem = f"{name}_reference_{digest}"

    def seconds_of(path: Path) -> float | None:
        seconds_path = path.with_suffix(".seconds")
        return float(seconds_path.read_text()) if seconds_path.exists() else None

    path = out / f"{stem}_{samples}spp.exr"
    if path.exists():
        return read_exr(path), seconds_of(path)
    kept = {int(p.stem[len(stem) + 1:-3]): p for p in out.glob(f"{stem}_*spp.exr")
            if p.stem[len(stem) + 1:-3].isdigit()}
    fewer = max((n for n in kept if n < samples), default=None)
    previous = (read_exr(kept[fewer]), fewer) if fewer is not None else None
    result = render(samples, previous)
    earlier = seconds_of(kept[fewer]) if fewer is not None else 0.0
    seconds = None if earlier is None else earlier + result.seconds
    if seconds is not None:  # before the image: an image is never kept with a time missing by accident
        with atomic_path(path.with_suffix(".seconds")) as tmp:
            tmp.write_text(f"{seconds}\n")
    write_exr(path, result.rgba)
    if preview:
        write_png(out / f"{name}_reference.png", to_srgb8(result.rgba[..., :3]))
    return result.rgba, seconds
