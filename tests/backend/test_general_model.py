"""The shipped general model (albedo and g as inputs): chosen for white clouds, brighter
at higher albedo, and a dense white validation cloud within 5% of path tracing."""

import json

import pytest
import torch

from rpnn.bench.generalization import case_scene
from rpnn.cli import main
from rpnn.neural.catalogue import MODELS, load_for_scene, select_model
from rpnn.neural.datagen import DatagenConfig, generate_shard
from rpnn.neural.descriptor import Descriptor
from rpnn.neural.model_io import load_model
from rpnn.neural.plan import explicit_bounces_for
from rpnn.neural.renderer import render_rpnn
from rpnn.render import render_path_traced
from rpnn.scene.build import build_render_scene
from rpnn.scene.format import parse_scene

GENERAL = MODELS / "rpnn-general-k10-w64.safetensors"


def test_white_and_anisotropic_clouds_get_the_general_model():
    assert select_model(300.0, albedo=[1.0] * 3, g=0.857) == GENERAL
    assert select_model(50.0, albedo=[0.9] * 3, g=0.0) == GENERAL
    assert select_model(50.0, albedo=[0.99] * 3, g=0.857) != GENERAL  # the albedo-0.99 models were trained there


def test_the_general_model_is_brighter_at_higher_albedo():
    """On descriptors of held-out training-style clouds, mean L_i rises from albedo 0.85
    to 0.95 to 1, at g 0 and 0.857 alike."""
    model = load_model(GENERAL)
    config = DatagenConfig(points_per_shard=64, paths_per_point=1, resolution=32, levels=10, min_albedo=0.8,
                           cloud_size_mfp=(30.0, 300.0), max_bounces=1)
    shard = generate_shard(config, "validation", 3)
    descriptor = Descriptor(shard["densities"].float(), shard["gamma"])
    with torch.no_grad():
        for g in (0.0, 0.857):
            means = [float(model.network.predict(descriptor, torch.tensor(a), torch.tensor(g)).mean())
                     for a in (0.85, 0.95, 1.0)]
            assert means[0] < means[1] < means[2], (g, means)


def _rpnn_over_path_traced(tmp_path, g: float) -> float:
    """Image mean of the RPNN (the model the renderer picks) over the path tracer's on a
    white (albedo 1.0), 300-mfp cloud of the generator no model trains on, at 24²."""
    data = case_scene(0, tmp_path, 24, 1.0, {"type": "henyey_greenstein", "g": g}, 300.0)
    scene_file = parse_scene(data)
    scene = build_render_scene(scene_file)
    model, path, _ = load_for_scene(None, scene_file, scene)
    assert path == GENERAL
    samples = 128
    predicted = render_rpnn(scene, model, samples, 1, explicit_bounces=explicit_bounces_for(samples, True)).rgba
    return float(predicted[..., :3].mean() / render_path_traced(scene, 256, 2, 16384).rgba[..., :3].mean())


@pytest.mark.parametrize("g", [0.5, 0.857])
def test_a_dense_white_held_out_cloud_is_within_five_percent_of_path_tracing(tmp_path, g):
    """At g 0.857 the model trained on the log loss was 11% too dark here (0.894)."""
    assert _rpnn_over_path_traced(tmp_path, g) == pytest.approx(1.0, abs=0.05)


def test_the_general_model_names_its_measured_weakness(tmp_path):
    data = case_scene(0, tmp_path, 8, 1.0, {"type": "henyey_greenstein", "g": 0.857}, 300.0)
    scene_file = parse_scene(data)
    _, _, warnings = load_for_scene(None, scene_file, build_render_scene(scene_file))
    assert any("measured weakness" in w and "too dark" in w for w in warnings)


def test_at_few_samples_the_general_model_takes_an_explicit_bounce_and_is_brighter_for_it(tmp_path, capsys):
    """The network at the first collision is the darker estimator on a held-out white
    cloud (0.92 against 0.97 of the path tracer at 128², 4 spp): `auto` gives the general
    model one explicit bounce at every sample count, the albedo-0.99 models none below 128."""
    data = case_scene(0, tmp_path, 24, 1.0, {"type": "henyey_greenstein", "g": 0.857}, 300.0)
    scene_file = parse_scene(data)
    scene = build_render_scene(scene_file)
    model, _, _ = load_for_scene(None, scene_file, scene)
    reference = render_path_traced(scene, 512, 2, 16384).rgba[..., :3].mean()
    ratio = {b: float(render_rpnn(scene, model, 16, 1, explicit_bounces=b).rgba[..., :3].mean() / reference)
             for b in (0, 1)}
    assert abs(ratio[1] - 1.0) < abs(ratio[0] - 1.0) - 0.02
    assert explicit_bounces_for(4, conditioned=True) == 1 and explicit_bounces_for(4, conditioned=False) == 0
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(data))
    assert main(["render", str(path), "-o", str(tmp_path / "x.exr"), "--method", "rpnn", "--samples", "2",
                 "--progress", "none", "--threads", "1"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out.strip().splitlines()[-1])["explicit_bounces"] == 1
    assert "1 explicit bounce (auto)" in captured.err
