"""Cloud generators: one registry, deterministic grids in range, the shapes their names
promise, and a held-out generator that never makes training data."""

import json
from dataclasses import asdict

import numpy as np
import pytest
import torch

from rpnn.neural import datagen
from rpnn.neural.datagen import BEFORE_GENERATORS, DatagenConfig, write_config
from rpnn.volume.generators import GENERATORS, HELD_OUT, TRAINING_GENERATORS, lattice_noise, split_generators
from rpnn.volume.procedural import cumulus, random_cloud_shape

N = 48


def _extent(values: np.ndarray) -> np.ndarray:
    """Extent (x, y, z) of the voxels above 5% density, in grid units (the grid spans 2)."""
    index = np.argwhere(values > 0.05)
    return (index.max(axis=0) - index.min(axis=0) + 1) * 2.0 / values.shape[0]


def _solid_fraction(values: np.ndarray) -> float:
    """Fraction of the cloud's bounding box denser than half the peak."""
    index = np.argwhere(values > 0.05)
    box = values[tuple(slice(lo, hi + 1) for lo, hi in zip(index.min(axis=0), index.max(axis=0)))]
    return float((box > 0.5 * values.max()).mean())


def _clouds(name: str, count: int = 3) -> list[np.ndarray]:
    """The generator at its defaults, then `count` - 1 random draws."""
    rng = np.random.default_rng(17)
    return [GENERATORS[name].make(N, 5)] + [GENERATORS[name].random(rng, N) for _ in range(count - 1)]


def test_the_registry_has_every_kind_and_one_held_out():
    assert set(GENERATORS) == {"cumulus", "stratus", "towering", "wisps", "noise"}
    assert HELD_OUT in GENERATORS and HELD_OUT not in TRAINING_GENERATORS
    assert set(TRAINING_GENERATORS) | {HELD_OUT} == set(GENERATORS)
    for generator in GENERATORS.values():
        assert generator.description and generator.parameters
        for key, p in generator.parameters.items():
            assert p.low < p.high and p.low <= p.default <= p.high and p.meaning, (generator.name, key)


@pytest.mark.parametrize("name", list(GENERATORS))
def test_grids_are_deterministic_in_range_and_leave_torch_threads_alone(name):
    previous = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        first = GENERATORS[name].make(N, 3)
        assert torch.get_num_threads() == 2
        np.testing.assert_array_equal(first, GENERATORS[name].make(N, 3))
        assert not np.array_equal(first, GENERATORS[name].make(N, 4))
        a, b = (GENERATORS[name].random(np.random.default_rng(8), N) for _ in range(2))
        np.testing.assert_array_equal(a, b)
    finally:
        torch.set_num_threads(previous)
    for values in (first, a):
        assert values.dtype == np.float32 and values.shape == (N,) * 3
        assert values.min() >= 0.0 and values.max() <= 1.0 and values.max() > 0.5
        assert not values[[0, -1]].any() and not values[:, [0, -1]].any() and not values[:, :, [0, -1]].any()


@pytest.mark.parametrize("gradient", [False, True])
def test_lattice_noise_is_fade_interpolated_value_or_gradient_noise(gradient):
    # The one-grid_sample evaluation against the textbook sum over the 8 lattice corners.
    points = np.random.default_rng(1).uniform(-3.0, 5.0, (50, 3))
    got = lattice_noise(torch.from_numpy(points).float(), np.random.default_rng(2), gradient).numpy()
    lo = np.floor(points.min(axis=0))
    size = (np.floor((points - lo).max(axis=0)) + 2).astype(int)
    rng = np.random.default_rng(2)
    if gradient:
        table = rng.normal(size=(*size, 3))
        table /= np.linalg.norm(table, axis=-1, keepdims=True)
    else:
        table = rng.uniform(-1.0, 1.0, size)
    for point, value in zip(points - lo, got):
        base = np.floor(point).astype(int)
        f = point - base
        fade = f ** 3 * (f * (f * 6 - 15) + 10)
        expected = 0.0
        for corner in np.ndindex(2, 2, 2):
            weight = np.prod(np.where(corner, fade, 1 - fade))
            lattice = table[tuple(base + corner)]
            expected += weight * (1.6 * lattice @ (f - corner) if gradient else lattice)
        assert value == pytest.approx(expected, abs=2e-5)


def test_parameters_outside_their_range_or_unknown_are_refused():
    with pytest.raises(ValueError, match=r"thickness = 0.9 is outside its range \[0.06, 0.25\]"):
        GENERATORS["stratus"].make(N, 1, thickness=0.9)
    with pytest.raises(ValueError, match="has no parameter depth"):
        GENERATORS["stratus"].make(N, 1, depth=0.1)


def test_stratus_is_flat():
    for values in _clouds("stratus"):
        x, y, z = _extent(values)
        assert z < 0.3 * min(x, y) and min(x, y) > 1.2


def test_towering_clouds_are_taller_than_wide():
    for values in _clouds("towering"):
        x, y, z = _extent(values)
        assert z > 1.1 and z > max(x, y)
    anvil = GENERATORS["towering"].make(N, 5, anvil=1.0)
    congestus = GENERATORS["towering"].make(N, 5, anvil=0.0)
    top = slice(int(0.85 * N) - 6, int(0.85 * N))  # the anvil spreads the top
    assert (anvil[:, :, top] > 0.5).sum() > 1.5 * (congestus[:, :, top] > 0.5).sum()


def test_wisps_are_thin_streaks():
    cumulus_solid = min(_solid_fraction(v) for v in _clouds("cumulus"))
    for values in _clouds("wisps"):
        x, y, z = _extent(values)
        assert z < 0.5 * min(x, y)
        assert _solid_fraction(values) < 0.1 < cumulus_solid
    # Streaks run along the wind: density varies more across it than along it.
    along_x = GENERATORS["wisps"].make(N, 2, wind=0.0, curl=0.0)
    assert np.abs(np.diff(along_x, axis=1)).sum() > 2.0 * np.abs(np.diff(along_x, axis=0)).sum()


def test_the_noise_volume_is_a_ragged_ball():
    for values in _clouds("noise"):
        x, y, z = _extent(values)
        assert 0.4 < z < max(x, y) < 1.95  # squashed by the falloff, inside the grid
        assert _solid_fraction(values) < 0.35


def test_cumulus_draws_what_rpnn_datagen_always_drew():
    # The registry's cumulus entry consumes the random stream as random_cloud_shape did,
    # so training data made before the registry is reproduced.
    rng, old = np.random.default_rng(21), np.random.default_rng(21)
    np.testing.assert_array_equal(GENERATORS["cumulus"].random(rng, 24),
                                  cumulus(random_cloud_shape(old, 24), seed=int(old.integers(1 << 31))))


class _Recorder:
    """Stands in for every generator: records which one datagen asked for."""

    def __init__(self):
        self.names: list[str] = []

    def registry(self) -> dict:
        def build(name):
            def random(rng, resolution):
                self.names.append(name)
                return np.pad(np.ones((4, 4, 4), dtype=np.float32), 2)
            return type("Fake", (), {"random": staticmethod(random)})()
        return {name: build(name) for name in GENERATORS}


def test_the_held_out_generator_never_makes_training_data(monkeypatch):
    recorder = _Recorder()
    monkeypatch.setattr(datagen, "GENERATORS", recorder.registry())
    rng = np.random.default_rng(0)
    for _ in range(200):
        datagen._cloud(DatagenConfig(), rng, "train")
    assert HELD_OUT not in recorder.names and set(recorder.names) == set(TRAINING_GENERATORS)
    recorder.names.clear()
    for _ in range(200):
        datagen._cloud(DatagenConfig(), rng, "validation")
    assert set(recorder.names) == set(GENERATORS)
    with pytest.raises(ValueError, match="both held out and used for training"):
        datagen._cloud(DatagenConfig(generators=("cumulus", HELD_OUT)), rng, "train")
    with pytest.raises(ValueError, match="unknown cloud generator fog"):
        split_generators(("fog",), (), "train")


def test_data_from_before_the_generators_stays_cumulus_only(tmp_path):
    # A datagen.json without the generator settings was made with cumulus clouds only.
    old = {k: v for k, v in json.loads(json.dumps(asdict(DatagenConfig()))).items() if k not in BEFORE_GENERATORS}
    (tmp_path / "datagen.json").write_text(json.dumps(old))
    write_config(tmp_path, DatagenConfig(generators=("cumulus",), held_out=()))
    with pytest.raises(ValueError, match="other settings"):
        write_config(tmp_path, DatagenConfig())
    rng, direct = np.random.default_rng(4), np.random.default_rng(4)
    medium = datagen._cloud(DatagenConfig(generators=("cumulus",), held_out=()), rng, "validation")
    np.testing.assert_array_equal(medium.values.numpy(), GENERATORS["cumulus"].random(direct, 64))

