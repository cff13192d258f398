"""Image error metrics: relMSE, HDR-FLIP, mean ratio; and a difference image."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .errors import RpnnError

RELMSE_EPSILON = 0.01
# flip_evaluator ends the whole process (exit 255, "Start exposure must be smaller than
# stop exposure") when the reference's brightest luminance is below its median floor of
# 2^-23: measured, its exposure range then starts above where it stops.
FLIP_MIN_LUMINANCE = 2.0**-23 * 1.01


@dataclass
class Metrics:
    relmse: float  # mean over pixels and channels of (test - ref)^2 / (ref^2 + eps)
    flip: float  # mean HDR-FLIP (Andersson et al. 2021), linear RGB inputs
    mean_ratio: float  # mean(test) / mean(ref) over RGB
    rmse: float

    def as_dict(self) -> dict:
        return asdict(self)


def relmse(test: np.ndarray, reference: np.ndarray, epsilon: float = RELMSE_EPSILON,
           mask: np.ndarray | None = None) -> float:
    """Mean of (test - ref)^2 / (ref^2 + eps) over channels and pixels (of `mask` if given)."""
    t = np.asarray(test, dtype=np.float64)[..., :3]
    r = np.asarray(reference, dtype=np.float64)[..., :3]
    per_pixel = np.mean((t - r) ** 2 / (r * r + epsilon), axis=-1)
    return float(per_pixel[mask].mean() if mask is not None else per_pixel.mean())


def _linear_rgb(image: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.maximum(image[..., :3], 0.0), dtype=np.float32)


def check_flip_reference(linear_rgb: np.ndarray) -> None:
    """Refuse a reference too dark for HDR-FLIP's exposure rule before FLIP sees it."""
    brightest = float(np.max(linear_rgb.reshape(-1, 3) @ np.array([0.2126, 0.7152, 0.0722]), initial=0.0))
    if not brightest >= FLIP_MIN_LUMINANCE:
        raise RpnnError(f"the reference is black or nearly (brightest luminance {brightest:.3g}, HDR-FLIP needs "
                        f"{FLIP_MIN_LUMINANCE:.3g} or more), so HDR-FLIP is undefined",
                        "compare against a reference with light in it")


def flip_exposures(reference: np.ndarray, pixels: np.ndarray) -> dict:
    """HDR-FLIP's exposure range by its own rule (start from the largest luminance, stop
    from the median) taken over the reference's `pixels` (H, W bool) only. By default the
    rule sees the whole frame: where over half of it is black sky the median is zero and
    the range ends 10-24 stops up, judging near-black pixels at up to 16-million-fold gain
    (docs/rpnn.md, "FLIP's exposure range")."""
    import flip_evaluator  # imported here: its OpenMP runtime is only needed for comparisons

    inside = _linear_rgb(reference)[pixels][None]
    check_flip_reference(inside)
    _, _, parameters = flip_evaluator.evaluate(inside, inside, "HDR", applyMagma=False)
    return {"startExposure": parameters["startExposure"], "stopExposure": parameters["stopExposure"]}


def hdr_flip_map(test: np.ndarray, reference: np.ndarray, exposures: dict | None = None) -> np.ndarray:
    """Per-pixel HDR-FLIP error (H, W); `exposures` (flip_exposures) overrides FLIP's
    exposure range."""
    import flip_evaluator

    r = _linear_rgb(reference)
    if not exposures:
        check_flip_reference(r)
    error_map, _, _ = flip_evaluator.evaluate(r, _linear_rgb(test), "HDR", applyMagma=False,
                                              parameters=dict(exposures or {}))
    return np.asarray(error_map).reshape(r.shape[:2])


def hdr_flip(test: np.ndarray, reference: np.ndarray, mask: np.ndarray | None = None,
             exposures: dict | None = None) -> float:
    """Mean HDR-FLIP, over the pixels of `mask` if given."""
    error_map = hdr_flip_map(test, reference, exposures)
    return float(error_map[mask].mean() if mask is not None else error_map.mean())


def compare_images(test: np.ndarray, reference: np.ndarray) -> Metrics:
    if test.shape[:2] != reference.shape[:2]:
        raise ValueError(f"image sizes differ: {test.shape[1]}x{test.shape[0]} vs "
                         f"{reference.shape[1]}x{reference.shape[0]}")
    t = np.asarray(test, dtype=np.float64)[..., :3]
    r = np.asarray(reference, dtype=np.float64)[..., :3]
    ref_mean = float(r.mean())
    return Metrics(relmse=relmse(t, r), flip=hdr_flip(t, r),
                   mean_ratio=float(t.mean()) / ref_mean if ref_mean > 0 else float("nan"),
                   rmse=float(np.sqrt(np.mean((t - r) ** 2))))


def difference_image(test: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Signed difference test - reference in RGB, alpha 1."""
    diff = np.ones(test.shape[:2] + (4,), dtype=np.float32)
    diff[..., :3] = test[..., :3] - reference[..., :3]
    return diff
