"""Hostile model files: every field of the description checked for type, finiteness and
range, non-finite weights refused at load, never a traceback."""

import json
import math

import numpy as np
import pytest
import torch

from rpnn.cli import main
from rpnn.errors import RpnnError
from rpnn.neural.descriptor import DescriptorConfig
from rpnn.neural.model_io import ModelFile, load_model, save_model
from rpnn.neural.network import NetworkConfig, RadiancePredictor
from scenes import box_matrix, scene_dict, set_at, write_grid, write_scene

DOMAIN = {"albedo": [0.98, 1.0], "phase": {"type": "henyey_greenstein", "g": 0.0, "tolerance": 0.02},
          "cloud_size_mfp": [0.0, 1000.0], "max_bounces": 64}


@pytest.fixture
def model(tmp_path):
    torch.manual_seed(0)
    path = tmp_path / "m.safetensors"
    save_model(path, ModelFile(RadiancePredictor(NetworkConfig(levels=2, width=8)), DescriptorConfig(2, 0.5),
                               domain=json.loads(json.dumps(DOMAIN)), info={"note": "test"}))
    return path


def _edit(path, change):
    json_path = path.with_suffix(".json")
    description = json.loads(json_path.read_text())
    change(description)
    json_path.write_text(json.dumps(description))


def _set(keys, value):
    return lambda description: set_at(description, keys, value)


def test_the_fixture_model_loads(model):
    loaded = load_model(model)
    assert loaded.network.config == NetworkConfig(2, 8) and loaded.domain["max_bounces"] == 64


@pytest.mark.parametrize("keys, value", [
    (["network", "width"], "8"), (["network", "width"], 8.0), (["network", "width"], 10**9),
    (["network", "levels"], True), (["network", "levels"], 0), (["network", "levels"], None),
    (["descriptor", "base_spacing_mfp"], "0.5"), (["descriptor", "base_spacing_mfp"], -0.5),
    (["descriptor", "base_spacing_mfp"], 1e308), (["descriptor", "levels"], 3),
    (["version"], True), (["version"], "1"), (["format"], 7),
    (["domain"], [1, 2]), (["domain", "albedo"], [0.5]), (["domain", "albedo"], [0.9, 1.5]),
    (["domain", "albedo"], [1.0, 0.5]), (["domain", "albedo"], ["a", 1]),
    (["domain", "phase", "g"], 3.0), (["domain", "phase", "g"], "0"), (["domain", "phase", "tolerance"], -1),
    (["domain", "phase", "type"], "rayleigh"), (["domain", "phase"], "hg"),
    (["domain", "cloud_size_mfp"], [-1, 5]), (["domain", "max_bounces"], -3), (["domain", "max_bounces"], 2.5),
    (["info"], "text"), (["weights_sha256"], 5),
])
def test_a_wrong_description_field_is_named(model, keys, value):
    _edit(model, _set(keys, value))
    with pytest.raises(RpnnError) as error:
        load_model(model)
    assert str(error.value.problem).count("'") >= 2 and error.value.fix
    named = keys[-1] if keys[0] not in ("version", "format") else "version"
    assert named in error.value.problem or "levels" in error.value.problem


@pytest.mark.parametrize("text, words", [
    ('{"format": "rpnn-model", "version": 1, "network": {"levels": NaN, "width": 8}}', "NaN is not a JSON number"),
    ('{"format": "rpnn-model", "version": 1, "domain": {"albedo": [0, Infinity]}}', "Infinity"),
    ("[" * 100000 + "]" * 100000, "nested too deeply"),
    ("[1, 2]", "not a JSON object"),
    ('{"format": ', "not valid JSON"),
])
def test_a_malformed_description_is_named(model, text, words):
    model.with_suffix(".json").write_text(text)
    with pytest.raises(RpnnError, match=words):
        load_model(model)


def test_a_description_that_is_not_utf8_is_named(model):
    model.with_suffix(".json").write_bytes(b'{"format": "rpnn-model\xff\xfe"}')
    with pytest.raises(RpnnError, match="not UTF-8"):
        load_model(model)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_weights_are_refused_at_load(tmp_path, bad):
    network = RadiancePredictor(NetworkConfig(levels=2, width=8))
    with torch.no_grad():
        network.head[-1].weight[0, 3] = bad
    path = tmp_path / "nan.safetensors"
    save_model(path, ModelFile(network, DescriptorConfig(2, 0.5), domain=DOMAIN))
    with pytest.raises(RpnnError, match="NaN or infinite values .*head"):
        load_model(path)


def test_a_render_with_a_nan_model_fails_with_exit_2(tmp_path, capsys):
    network = RadiancePredictor(NetworkConfig(levels=2, width=8))
    with torch.no_grad():
        network.blocks[0].fc1.bias[:] = math.nan
    model = tmp_path / "nan.safetensors"
    save_model(model, ModelFile(network, DescriptorConfig(2, 0.5), domain=DOMAIN))
    vdb = write_grid(tmp_path, np.ones((4, 4, 4), np.float32))
    scene = write_scene(tmp_path, scene_dict(str(vdb), box_matrix(1.0, 4), samples=1, albedo=(0.99, 0.99, 0.99)))
    out = tmp_path / "out.exr"
    out.write_bytes(b"previous")
    status = main(["render", str(scene), "-o", str(out), "--method", "rpnn", "--model", str(model),
                   "--progress", "none"])
    err = capsys.readouterr().err
    assert status == 2 and "NaN or infinite values" in err and "Traceback" not in err
    assert out.read_bytes() == b"previous"


@pytest.mark.parametrize("kind", ["folder", "missing_json", "json_folder"])
def test_model_paths_that_are_not_files(tmp_path, model, kind):
    if kind == "folder":
        path = tmp_path / "dir.safetensors"
        path.mkdir()
    elif kind == "missing_json":
        path = model
        model.with_suffix(".json").unlink()
    else:
        path = model
        model.with_suffix(".json").unlink()
        model.with_suffix(".json").mkdir()
    with pytest.raises(RpnnError, match="is a folder" if kind != "missing_json" else "does not exist"):
        load_model(path)
