"""`rpnn bench flicker --frames-from`: temporal noise of EXR sequences rendered elsewhere."""

import json

import numpy as np
import pytest

from rpnn.bench.flicker import rendered_sequences_noise
from rpnn.errors import RpnnError
from rpnn.image_io import write_exr


def _sequence(folder, frames):
    folder.mkdir()
    for index, frame in enumerate(frames):
        write_exr(folder / f"{index:04d}.exr", frame)


def test_noise_of_rendered_frames_matches_its_expectation(tmp_path):
    rng = np.random.default_rng(1)
    level, sigma = 0.5, 0.05
    ramp = np.linspace(0.4, 0.6, 10)  # a smooth change, which second differences do not count
    _sequence(tmp_path / "smooth", [np.full((8, 8, 4), value, np.float32) for value in ramp])
    _sequence(tmp_path / "noisy", [np.float32(level + rng.normal(0, sigma, (32, 32, 4))) for _ in range(10)])
    summary = rendered_sequences_noise([tmp_path / "smooth", tmp_path / "noisy"], tmp_path / "out")
    assert summary[str(tmp_path / "smooth")]["temporal_noise"] < 1e-10
    # per-frame noise of variance s^2 around M: about s^2 / (M^2 + 0.01)
    expected = sigma ** 2 / (level ** 2 + 0.01)
    assert summary[str(tmp_path / "noisy")]["temporal_noise"] == pytest.approx(expected, rel=0.15)
    assert json.loads((tmp_path / "out" / "flicker.json").read_text())["sequences"] == summary


def test_too_few_frames_are_refused(tmp_path):
    _sequence(tmp_path / "short", [np.zeros((4, 4, 4), np.float32)] * 2)
    with pytest.raises(RpnnError, match="holds 2 EXR frames"):
        rendered_sequences_noise([tmp_path / "short"], tmp_path / "out")
