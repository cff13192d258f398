"""`rpnn bench chart`'s denoised rungs (Cycles with its own OpenImageDenoise) and time ratios."""

from pathlib import Path

import numpy as np
import pytest

from rpnn.bench.chart import CYCLES_VARIANTS, cycles_rung, time_ratios
from rpnn.bench.common import scene_copy
from rpnn.compare import relmse
from rpnn.scene.format import load_scene_file

MEDIUM = Path(__file__).parents[2] / "samples" / "bench" / "medium.json"


@pytest.mark.bench
def test_cycles_oidn_rungs_are_denoised_and_less_noisy(tmp_path):
    pytest.importorskip("bpy")
    scene = load_scene_file(scene_copy(MEDIUM, 48, tmp_path))
    _, reference = cycles_rung(scene, tmp_path / "ref.exr", 512, 2)
    _, raw = cycles_rung(scene, tmp_path / "raw.exr", 4, 2)
    raw_error = relmse(raw, reference)
    for label in ("Cycles + OIDN", "Cycles + OIDN, adaptive"):
        _, image = cycles_rung(scene, tmp_path / "dn.exr", 4, 2, **CYCLES_VARIANTS[label])
        assert np.abs(image[..., :3] - raw[..., :3]).max() > 1e-2, label  # the denoiser ran
        # Smoother: its error against the converged render well below the raw render's.
        assert relmse(image, reference) < raw_error / 3, (label, relmse(image, reference), raw_error)


def _rows(label: str, times, errors) -> list[dict]:
    return [{"label": label, "spp": 2 ** i, "seconds": t, "relmse_without_reference_noise": e, "flip": e}
            for i, (t, e) in enumerate(zip(times, errors))]


def test_time_ratios_are_each_baselines_time_for_the_subjects_error():
    subject = _rows("RPNN", [1.0, 2.0, 4.0], [0.1, 0.05, 0.05])  # converged at its 2nd rung: 0.05 in 2 s
    baseline = _rows("Cycles", [1.0, 10.0, 100.0], [1.0, 0.1, 0.01])  # error x time = 1: 0.05 takes 20 s
    ratios = time_ratios(subject, {"Cycles": baseline}, pixels=64 * 64)
    for metric in ("relmse_without_reference_noise", "flip"):
        entry = ratios[metric]
        assert entry["spp"] == 2 and entry["seconds"] == 2.0
        assert entry["vs"]["Cycles"]["kind"] == "interpolated"
        assert entry["vs"]["Cycles"]["value"] == pytest.approx(10.0)
        frame = 1920 * 1080 / (64 * 64) / 60.0  # minutes per second of a 64x64 render, scaled to 1080p
        assert entry["frame_minutes"]["subject"] == pytest.approx(2.0 * frame)
        assert entry["frame_minutes"]["Cycles"] == pytest.approx(20.0 * frame)


def test_a_denoised_ladder_that_flattens_is_timed_at_its_first_crossing():
    # A denoised ladder: its error falls, stays flat, then rises a little (over-smoothing is
    # not what ends it; the estimate only must not divide by the flat segment).
    baseline = _rows("path tracer + OIDN", [1.0, 2.0, 4.0, 8.0], [0.2, 0.1, 0.1, 0.12])
    subject = _rows("RPNN", [1.0, 2.0], [0.1, 0.1])
    ratios = time_ratios(subject, {"path tracer + OIDN": baseline}, pixels=None)
    ratio = ratios["relmse_without_reference_noise"]["vs"]["path tracer + OIDN"]
    assert ratio["kind"] == "interpolated" and ratio["value"] == pytest.approx(2.0)
    assert "frame_minutes" not in ratios["flip"]
