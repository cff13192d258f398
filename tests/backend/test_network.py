"""The progressive-feeding network and its model files."""

import json

import numpy as np
import pytest
import torch

from rpnn.neural.descriptor import POINTS_PER_LEVEL, Descriptor, DescriptorConfig
from rpnn.errors import RpnnError
from rpnn.neural.model_io import ModelFile, load_model, save_model
from rpnn.neural.network import NetworkConfig, RadiancePredictor, gamma_deviance, log_loss


def test_paper_size_has_about_1_3_million_weights():
    count = sum(p.numel() for p in RadiancePredictor(NetworkConfig(levels=10, width=200)).parameters())
    assert 1.25e6 < count < 1.4e6


def _synthetic(n, levels, seed):
    gen = torch.Generator().manual_seed(seed)
    densities = torch.rand((n, levels, POINTS_PER_LEVEL), generator=gen)
    gamma = torch.rand(n, generator=gen) * np.pi
    # A smooth target that depends on a fine and a coarse level and on gamma.
    target = torch.exp(-2 * densities[:, 0].mean(1)) * (1.5 + torch.cos(gamma)) * (1 + densities[:, -1, :9].mean(1))
    return densities, gamma, target


def test_tiny_training_lowers_the_loss():
    torch.manual_seed(0)
    net = RadiancePredictor(NetworkConfig(levels=3, width=32))
    densities, gamma, target = _synthetic(512, 3, 1)
    optimizer = torch.optim.Adam(net.parameters(), lr=3e-3)
    with torch.no_grad():
        before = float(log_loss(net(densities, gamma), target))
    for _ in range(150):
        optimizer.zero_grad()
        loss = log_loss(net(densities, gamma), target)
        loss.backward()
        optimizer.step()
    held_out = _synthetic(256, 3, 2)
    with torch.no_grad():
        after = float(log_loss(net(held_out[0], held_out[1]), held_out[2]))
    assert after < 0.2 * before


@pytest.mark.parametrize("loss, expected", [(log_loss, "geometric"), (gamma_deviance, "arithmetic")])
def test_the_losses_optimum_is_the_geometric_or_the_arithmetic_mean(loss, expected):
    """One output fitted to heavy-tailed noisy targets (log-normal, like few-path
    estimates of L_i): the log loss settles on the geometric mean of 1 + target, which
    lies well below the mean; the Gamma deviance on the mean itself."""
    target = torch.exp(torch.randn(20_000, generator=torch.Generator().manual_seed(0)) * 1.5)
    output = torch.zeros(1, requires_grad=True)
    optimizer = torch.optim.Adam([output], lr=0.05)
    for _ in range(600):
        optimizer.zero_grad()
        loss(output.expand_as(target), target).backward()
        optimizer.step()
    fitted = float(torch.expm1(output))
    mean = float(target.mean())
    geometric = float(torch.expm1(torch.log1p(target).mean()))
    assert geometric < 0.8 * mean
    assert fitted == pytest.approx(geometric if expected == "geometric" else mean, rel=0.01)


def test_levels_feed_progressively_from_coarse_to_fine():
    torch.manual_seed(0)
    net = RadiancePredictor(NetworkConfig(levels=2, width=8))
    densities, gamma, _ = _synthetic(4, 2, 3)
    changed = densities.clone()
    changed[:, 1] += 1.0  # only the coarsest level
    with torch.no_grad():
        assert not torch.allclose(net(densities, gamma), net(changed, gamma))
    with pytest.raises(ValueError, match="expects"):
        net(densities[:, :1], gamma)


def _model():
    torch.manual_seed(1)
    return ModelFile(RadiancePredictor(NetworkConfig(levels=2, width=16)), DescriptorConfig(levels=2),
                     domain={"albedo": [0.95, 1.0], "phase_g": 0.857}, info={"note": "test"})


def test_save_load_round_trip_without_pickle(tmp_path):
    model = _model()
    path = tmp_path / "m.safetensors"
    save_model(path, model)
    assert (tmp_path / "m.json").is_file()
    assert path.read_bytes()[8:9] == b"{"  # safetensors: 8-byte length, then a JSON header
    loaded = load_model(path)
    d = Descriptor(torch.rand(5, 2, POINTS_PER_LEVEL), torch.rand(5))
    with torch.no_grad():
        torch.testing.assert_close(loaded.network.predict(d), model.network.predict(d))
    assert loaded.domain == model.domain and loaded.descriptor == model.descriptor


def test_tampered_weights_are_refused(tmp_path):
    path = tmp_path / "m.safetensors"
    save_model(path, _model())
    data = bytearray(path.read_bytes())
    data[-3] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(RpnnError, match="do not match their description"):
        load_model(path)


def test_mismatched_description_is_refused(tmp_path):
    path = tmp_path / "m.safetensors"
    save_model(path, _model())
    description = json.loads((tmp_path / "m.json").read_text())
    description["network"]["width"] = 32  # claims a different network than the weights hold
    (tmp_path / "m.json").write_text(json.dumps(description))
    with pytest.raises(RpnnError, match="do not fit the network"):
        load_model(path)
    description["network"]["width"] = 16
    description["version"] = 7
    (tmp_path / "m.json").write_text(json.dumps(description))
    with pytest.raises(RpnnError, match="version"):
        load_model(path)
    with pytest.raises(RpnnError, match="does not exist"):
        load_model(tmp_path / "other.safetensors")
