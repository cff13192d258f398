"""Albedo and g as network inputs: conditioned data, model files that declare their
inputs, per-channel queries, and honest albedo domains."""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from rpnn.errors import RpnnError
from rpnn.neural.catalogue import shipped_models
from rpnn.neural.datagen import MIN_ABSORPTION, DatagenConfig, generate_shard, shard_conditions
from rpnn.neural.descriptor import POINTS_PER_LEVEL, Descriptor, DescriptorConfig
from rpnn.neural.domain import check_domain
from rpnn.neural.model_io import ModelFile, load_model, save_model
from rpnn.neural.network import CONDITIONED, GAMMA_ONLY, NetworkConfig, RadiancePredictor, albedo_feature
from rpnn.neural.renderer import render_rpnn
from rpnn.neural.train import Samples, trained_domain
from rpnn.phase import mean_cosine, mie_fit
from rpnn.scene.build import build_render_scene
from rpnn.scene.format import load_scene_file
from rpnn.volume.procedural import CloudShape, cumulus
from scenes import box_matrix, perspective_camera, scene_dict, write_grid, write_scene

CONDITIONED_DATA = DatagenConfig(points_per_shard=16, paths_per_point=32, resolution=24, levels=3, min_albedo=0.8,
                                 max_bounces=1024)
SUN = {"direction": [0.3, 0.6, -0.74], "irradiance": [3.0, 3.0, 3.0], "angle": 0.0}


def test_conditioned_shards_carry_three_albedos_through_the_same_paths():
    shard = generate_shard(CONDITIONED_DATA, "train", 4)
    again = generate_shard(CONDITIONED_DATA, "train", 4)
    assert all(torch.equal(shard[k], again[k]) for k in shard)  # deterministic per shard index
    albedo = shard["albedo"]
    assert albedo.shape == (16, 3) and shard["target"].shape == (16, 3) and shard["g"].shape == (16,)
    assert (albedo[:, 0] == 1.0).all()  # white clouds, the common case, in every shard
    assert ((albedo[:, 1:] >= 0.8 - 1e-6) & (albedo[:, 1:] <= 1.0 - MIN_ABSORPTION + 1e-6)).all()
    # Every channel follows the same paths with throughput albedo^k, so L_i orders as the albedo.
    order = torch.argsort(albedo[0])
    target = shard["target"][:, order]
    assert (target[:, 2] >= target[:, 1]).all() and (target[:, 1] >= target[:, 0]).all()
    assert (target[:, 2] > target[:, 0]).any()


def test_unconditioned_data_keeps_its_albedo_and_g():
    plain = dataclasses.replace(CONDITIONED_DATA, min_albedo=None)
    assert shard_conditions(plain, 7)[1] == plain.phase_g
    np.testing.assert_array_equal(shard_conditions(plain, 7)[0], [0.99] * 3)
    shard = generate_shard(plain, "train", 4)
    assert "albedo" not in shard and shard["target"].shape == (16,)
    draws = [shard_conditions(CONDITIONED_DATA, seed) for seed in range(400)]
    absorption = 1.0 - np.array([a[1:] for a, _ in draws]).ravel()
    # 1 - albedo is log-uniform: as many draws in [0.001, 0.01] as in [0.01, 0.1].
    low, mid = np.sum(absorption < 0.01), np.sum((absorption >= 0.01) & (absorption < 0.1))
    assert abs(low - mid) < 0.25 * (low + mid)
    assert 0.0 <= min(g for _, g in draws) and max(g for _, g in draws) <= 0.95


def test_samples_pair_each_channel_with_its_albedo():
    shard = generate_shard(CONDITIONED_DATA, "train", 4)
    samples = Samples(shard)
    assert len(samples) == 48 and samples.inputs == CONDITIONED
    (densities, gamma, albedo, g), target = samples.batch(torch.tensor([0, 1, 2, 5]))
    assert torch.equal(albedo, torch.stack([shard["albedo"][0, 0], shard["albedo"][0, 1], shard["albedo"][0, 2],
                                            shard["albedo"][1, 2]]))
    assert torch.equal(target, torch.stack([shard["target"][0, 0], shard["target"][0, 1], shard["target"][0, 2],
                                            shard["target"][1, 2]]))
    assert torch.equal(densities[3], shard["densities"][1].float()) and g[3] == shard["g"][1]
    assert trained_domain({"min_albedo": 0.8, "phase_g_range": [0.0, 0.95]}) == {
        "albedo": [0.8, 1.0], "phase": {"type": "henyey_greenstein", "g": 0.475, "tolerance": 0.475}}
    assert trained_domain({"albedo": 0.99, "phase_g": 0.857})["albedo"] == [0.99, 0.99]


def test_albedo_input_resolves_the_orders_near_one():
    feature = albedo_feature(torch.tensor([0.8, 0.9, 0.99, 0.999, 1.0]))
    assert feature[-1] == pytest.approx(1.0) and (feature.diff() > 0.05).all()


def test_model_files_declare_their_inputs(tmp_path):
    torch.manual_seed(0)
    network = RadiancePredictor(NetworkConfig(2, 8, CONDITIONED))
    path = tmp_path / "m.safetensors"
    save_model(path, ModelFile(network, DescriptorConfig(2), domain={"albedo": [0.8, 1.0]}))
    loaded = load_model(path)
    assert loaded.network.config.inputs == CONDITIONED
    d = Descriptor(torch.rand(4, 2, POINTS_PER_LEVEL), torch.rand(4))
    with torch.no_grad():
        bright, dark = (loaded.network(d.densities, d.gamma, torch.full((4,), a), torch.full((4,), 0.5))
                        for a in (1.0, 0.8))
        assert not torch.allclose(bright, dark)
        with pytest.raises(ValueError, match="albedo and g"):
            loaded.network.predict(d)
    description = json.loads(path.with_suffix(".json").read_text())
    assert description["version"] == 2 and description["network"]["inputs"] == list(CONDITIONED)
    for inputs in (["gamma", "albedo"], "gamma", [["gamma"]]):
        description["network"]["inputs"] = inputs
        path.with_suffix(".json").write_text(json.dumps(description))
        with pytest.raises(RpnnError, match="network.inputs"):
            load_model(path)
    del description["network"]["inputs"]
    path.with_suffix(".json").write_text(json.dumps(description))
    with pytest.raises(RpnnError, match="expected"):
        load_model(path)


def test_version_1_files_load_with_gamma_alone(tmp_path):
    path = tmp_path / "old.safetensors"
    save_model(path, ModelFile(RadiancePredictor(NetworkConfig(2, 8)), DescriptorConfig(2)))
    description = json.loads(path.with_suffix(".json").read_text())
    description["version"] = 1
    del description["network"]["inputs"]
    path.with_suffix(".json").write_text(json.dumps(description))
    assert load_model(path).network.config.inputs == GAMMA_ONLY
    description["network"]["inputs"] = list(CONDITIONED)  # version 1 has no inputs key
    path.with_suffix(".json").write_text(json.dumps(description))
    with pytest.raises(RpnnError, match="expected"):
        load_model(path)


def _scene(tmp_path, albedo, phase=None):
    values = cumulus(CloudShape(resolution=24, noise_octaves=3), seed=5)
    path = write_scene(tmp_path, scene_dict(str(write_grid(tmp_path, values)), box_matrix(2.0, 24), density=20.0,
                                            albedo=albedo, phase=phase or {"type": "henyey_greenstein", "g": 0.6},
                                            suns=[SUN], camera=perspective_camera((0, -4.5, 0), (12, 9),
                                                                                  focal_length_mm=80.0)))
    scene_file = load_scene_file(path)
    return scene_file, build_render_scene(scene_file)


class _AlbedoEcho(RadiancePredictor):
    """A conditioned network whose log(1 + L_i) is 10 x albedo + g, whatever the descriptor."""

    def forward(self, densities, gamma, albedo=None, g=None):
        return (10.0 * albedo + g).expand(densities.shape[0])


def _echo_model(domain=None) -> ModelFile:
    return ModelFile(_AlbedoEcho(NetworkConfig(2, 4, CONDITIONED)), DescriptorConfig(2),
                     domain or {"albedo": [0.8, 1.0], "phase": {"type": "henyey_greenstein", "g": 0.475,
                                                                "tolerance": 0.475}})


def test_coloured_albedo_queries_each_channel_with_its_own(tmp_path):
    albedo = (1.0, 0.9, 0.8)
    _, scene = _scene(tmp_path, albedo)
    echo = render_rpnn(scene, _echo_model(), 4, 1, direct_samples=1).rgba
    # Same seeds, same collisions: the difference from a network predicting zero is
    # albedo x irradiance x L_i(albedo, g = 0.6) per channel.
    zero_network = RadiancePredictor(NetworkConfig(2, 4))
    with torch.no_grad():
        for p in zero_network.parameters():
            p.zero_()
    base = render_rpnn(scene, ModelFile(zero_network, DescriptorConfig(2)), 4, 1, direct_samples=1).rgba
    hit = base[..., 3]
    assert hit.mean() > 0.2
    for c, a in enumerate(albedo):
        expected = a * 3.0 * np.expm1(10.0 * np.float32(a) + np.float32(0.6)) * hit
        np.testing.assert_allclose(echo[..., c] - base[..., c], expected, rtol=1e-3, atol=1e-3)


def test_conditioned_domain_accepts_its_ranges_and_refuses_the_rest(tmp_path):
    model = _echo_model()
    for albedo, phase in (((1.0,) * 3, None), ((0.85, 0.9, 1.0), {"type": "henyey_greenstein", "g": 0.0})):
        scene_file, scene = _scene(tmp_path, albedo, phase)
        assert not any("albedo" in w for w in check_domain(model, scene_file, scene))
    for albedo, phase, message in (((0.7,) * 3, None, "outside the model's range"),
                                   ((1.0,) * 3, {"type": "henyey_greenstein", "g": 0.97}, "Henyey-Greenstein"),
                                   ((1.0,) * 3, {"type": "mie", "diameter_um": 10.0}, "not Mie")):
        scene_file, scene = _scene(tmp_path, albedo, phase)
        with pytest.raises(RpnnError, match=message):
            check_domain(model, scene_file, scene)


def test_mie_is_read_as_its_mean_cosine_where_the_model_records_it(tmp_path):
    mie = {"type": "mie", "diameter_um": 20.0}
    g = mean_cosine(mie_fit(20.0))
    phase = {"type": "henyey_greenstein", "g": 0.475, "tolerance": 0.475}
    measured = _echo_model({"albedo": [0.8, 1.0], "phase": {**phase, "mie": "measured 1% too dark"}})
    scene_file, scene = _scene(tmp_path, (1.0,) * 3, mie)
    (warning,) = check_domain(measured, scene_file, scene)
    assert f"g = {g:.3f}" in warning and "measured 1% too dark" in warning
    narrow = _echo_model({"albedo": [0.8, 1.0], "phase": {**phase, "g": 0.4, "tolerance": 0.4, "mie": "measured"}})
    with pytest.raises(RpnnError, match="mean cosine"):  # 20 um droplets scatter at g 0.88: outside [0, 0.8]
        check_domain(narrow, scene_file, scene)
    # The network is asked at g = the mean cosine (the echo's log(1 + L_i) is 10 albedo + g).
    echo = render_rpnn(scene, measured, 4, 1, direct_samples=1).rgba
    zero_network = RadiancePredictor(NetworkConfig(2, 4))
    with torch.no_grad():
        for p in zero_network.parameters():
            p.zero_()
    base = render_rpnn(scene, ModelFile(zero_network, DescriptorConfig(2)), 4, 1, direct_samples=1).rgba
    expected = 3.0 * np.expm1(np.float32(10.0) + np.float32(g)) * base[..., 3]
    np.testing.assert_allclose(echo[..., 0] - base[..., 0], expected, rtol=1e-3, atol=1e-3)


def test_shipped_models_claim_only_their_training_albedo(tmp_path):
    phase = {"type": "henyey_greenstein", "g": 0.857}
    for levels, width, path in shipped_models():
        model = load_model(path)
        trained = model.info["datagen"]
        if model.network.config.conditioned:
            assert model.domain["albedo"] == [trained["min_albedo"], 1.0]
            continue
        assert model.domain["albedo"] == [trained["albedo"]] * 2
        scene_file, scene = _scene(tmp_path, (0.99,) * 3, phase)
        assert not any("albedo" in w for w in check_domain(model, scene_file, scene))
        # White clouds, the common case: rendered, with the measured deficit named.
        scene_file, scene = _scene(tmp_path, (1.0,) * 3, phase)
        assert any("trained for ([0.99, 0.99])" in w and "too dark" in w
                   for w in check_domain(model, scene_file, scene))
        scene_file, scene = _scene(tmp_path, (0.9,) * 3, phase)
        with pytest.raises(RpnnError, match="outside the model's range"):
            check_domain(model, scene_file, scene)


def test_a_tolerated_albedo_range_needs_its_measurement(tmp_path):
    path = tmp_path / "m.safetensors"
    save_model(path, ModelFile(RadiancePredictor(NetworkConfig(2, 8)), DescriptorConfig(2),
                               domain={"albedo": [0.99, 0.99], "albedo_tolerated": [0.98, 1.0]}))
    with pytest.raises(RpnnError, match="albedo_warning"):
        load_model(path)


@pytest.mark.parametrize("domain, name", [({"warning": 5}, "domain.warning"), ({"warning": " "}, "domain.warning"),
                                           ({"phase": {"type": "henyey_greenstein", "mie": ""}}, "domain.phase.mie")])
def test_measurement_records_must_say_what_was_measured(tmp_path, domain, name):
    path = tmp_path / "m.safetensors"
    save_model(path, ModelFile(RadiancePredictor(NetworkConfig(2, 8)), DescriptorConfig(2), domain=domain))
    with pytest.raises(RpnnError, match=name):
        load_model(path)


@pytest.mark.train
def test_make_models_builds_the_general_model(tmp_path):
    """samples/train_models.sh's default preset, with tiny data and network: conditioned
    data, a model that declares albedo and g and claims the trained ranges."""
    repo = Path(__file__).resolve().parents[2]
    env = {**os.environ, "RPNN": str(Path(sys.executable).with_name("rpnn")), "WORK": str(tmp_path / "work"),
           "INSTALL": str(tmp_path / "models"), "SHARDS": "2", "VALIDATION_SHARDS": "1", "POINTS": "16",
           "VALIDATION_POINTS": "8", "TRAIN_PATHS": "8", "VALIDATION_PATHS": "8",
           "DATAGEN_ARGS": "--resolution 24 --max-bounces 512", "TRAIN_ARGS": "--batch 8", "LADDER": "2:8:1"}
    run = subprocess.run(["bash", str(repo / "samples/train_models.sh")], env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    model = load_model(tmp_path / "models" / "rpnn-general-k2-w8.safetensors")
    assert model.network.config.inputs == CONDITIONED
    assert model.domain["albedo"] == [0.8, 1.0] and model.domain["cloud_size_mfp"] == [5.0, 2000.0]
    assert model.domain["max_bounces"] == 512  # the later option wins
    assert model.info["loss"] == "gamma"  # the general recipe fits the targets' mean
    assert json.loads((tmp_path / "models" / "datagen-general.json").read_text())["min_albedo"] == 0.8


def test_select_model_prefers_a_model_trained_for_the_scene(tmp_path, monkeypatch):
    from rpnn.neural import catalogue

    for name, levels, albedo, phase in (
            ("rpnn-k5-w64", 5, [0.99, 0.99], {"type": "henyey_greenstein", "g": 0.857, "tolerance": 0.0}),
            ("rpnn-k7-w64", 7, [0.99, 0.99], {"type": "henyey_greenstein", "g": 0.857, "tolerance": 0.0}),
            ("rpnn-general-k10-w64", 10, [0.8, 1.0], {"type": "henyey_greenstein", "g": 0.475, "tolerance": 0.475})):
        (tmp_path / f"{name}.safetensors").write_bytes(b"")
        (tmp_path / f"{name}.json").write_text(json.dumps({"network": {"levels": levels, "width": 64},
                                                           "domain": {"albedo": albedo, "phase": phase}}))
    monkeypatch.setattr(catalogue, "MODELS", tmp_path)
    pick = lambda *args, **kwargs: catalogue.select_model(*args, **kwargs).stem  # noqa: E731
    assert pick(40.0, albedo=[0.99] * 3, g=0.857) == "rpnn-k5-w64"  # fewest levels that span, both cover
    assert pick(200.0, albedo=[0.99] * 3, g=0.857) == "rpnn-k7-w64"
    assert pick(40.0, albedo=[1.0] * 3, g=0.857) == "rpnn-general-k10-w64"  # only it was trained at 1.0
    assert pick(40.0, albedo=[0.99] * 3, g=0.3) == "rpnn-general-k10-w64"
    assert pick(40.0, albedo=[0.7] * 3, g=0.857) == "rpnn-k5-w64"  # none covers: by size, the domain refuses
    assert pick(40.0) == "rpnn-k5-w64"
    assert pick(40.0, albedo=[0.99] * 3, g=0.864, mie=True) == "rpnn-k5-w64"  # no model records Mie


def test_the_catalogue_picks_a_model_exactly_when_its_domain_check_accepts_the_scene(tmp_path):
    from rpnn.neural.catalogue import covers
    from rpnn.neural.domain import DOMAIN_SLACK

    domain = {"albedo": [0.9, 0.99], "phase": {"type": "henyey_greenstein", "g": 0.857, "tolerance": 0.0}}
    model = _echo_model(domain)
    # Just inside and just outside each bound: the slack is the same on both sides.
    for albedo, g, inside in (((0.99 + DOMAIN_SLACK / 2,) * 3, 0.857, True),
                              ((0.99 + 2 * DOMAIN_SLACK,) * 3, 0.857, False),
                              ((0.9 - DOMAIN_SLACK / 2,) * 3, 0.857, True),
                              ((0.95,) * 3, 0.857 + DOMAIN_SLACK / 2, True),  # refused by the domain check before
                              ((0.95,) * 3, 0.857 + 2 * DOMAIN_SLACK, False),
                              ((0.95,) * 3, 0.857 - 2 * DOMAIN_SLACK, False)):
        scene_file, scene = _scene(tmp_path, albedo, {"type": "henyey_greenstein", "g": g})
        try:
            accepted = not any("trained for" in w for w in check_domain(model, scene_file, scene))
        except RpnnError:
            accepted = False
        assert covers(domain, list(albedo), g) == accepted == inside, (albedo, g)


@pytest.mark.train
def test_a_trained_conditioned_model_is_brighter_at_higher_albedo(tmp_path):
    """Trained on a few conditioned clouds, the network has learnt that light grows with
    the albedo: on held-out descriptors its mean L_i rises from albedo 0.8 to 0.95 to 1."""
    from rpnn.cli import main

    common = ["--points-per-shard", "32", "--paths-per-point", "32", "--resolution", "24", "--min-albedo", "0.8",
              "--cloud-size-mfp", "10", "100", "--max-bounces", "1024"]
    assert main(["datagen", str(tmp_path / "train"), "--shards", "6", *common]) == 0
    assert main(["datagen", str(tmp_path / "val"), "--split", "validation", "--shards", "2", *common]) == 0
    assert main(["train", str(tmp_path / "train"), str(tmp_path / "val"), str(tmp_path / "m"), "--levels", "3",
                 "--width", "16", "--epochs", "30", "--batch", "64"]) == 0
    model = load_model(tmp_path / "m" / "model.safetensors")
    held_out = generate_shard(dataclasses.replace(CONDITIONED_DATA, points_per_shard=64, cloud_size_mfp=(10.0, 100.0)),
                              "validation", 5)
    d = Descriptor(held_out["densities"].float(), held_out["gamma"])
    with torch.no_grad():
        means = [float(model.network.predict(d, torch.tensor(a), held_out["g"]).mean()) for a in (0.8, 0.95, 1.0)]
    assert means[0] < means[1] < means[2]


@pytest.mark.parametrize("options, message", [
    (["--phase-g", "0.9", "0.1"], "not a range within [0, 1)"), (["--phase-g", "0", "1"], "not a range"),
    (["--min-albedo", "0.9995"], "not below 0.999"), (["--cloud-size-mfp", "50", "5"], "low end is above"),
])
def test_datagen_refuses_bad_conditioning_ranges(tmp_path, capsys, options, message):
    from rpnn.cli import main

    assert main(["datagen", str(tmp_path / "data"), "--shards", "1", *options]) == 2
    assert message in capsys.readouterr().err and not (tmp_path / "data").exists()
