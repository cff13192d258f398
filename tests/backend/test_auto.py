"""`--method auto`: the pilot's counts and noise, the choice from the cost model, refusals, the record."""

import json
from pathlib import Path

import numpy as np
import OpenEXR
import pytest

from rpnn import auto
from rpnn.bench.common import scene_copy
from rpnn.cli import main
from rpnn.image_io import write_exr
from rpnn.scene.build import build_render_scene
from rpnn.scene.format import load_scene_file

BENCH = Path(__file__).parents[2] / "samples" / "bench"


def _scene(tmp_path: Path, name: str, width: int = 32, **volume):
    """A bundled benchmark scene at `width`, with its volume's fields replaced by `volume`."""
    path = scene_copy(BENCH / f"{name}.json", width, tmp_path, f"{name}.json")
    data = json.loads(path.read_text())
    data["volumes"][0].update(volume)
    path.write_text(json.dumps(data))
    scene_file = load_scene_file(path)
    return path, scene_file, build_render_scene(scene_file)


def _choose(tmp_path, name, samples=64, **volume) -> auto.AutoChoice:
    _, scene_file, scene = _scene(tmp_path, name, **volume)
    return auto.choose(scene_file, scene, samples, scene_file.render.max_bounces)


def test_noise_per_sample_is_the_relmse_of_one_sample():
    rng = np.random.default_rng(0)
    mean, sigma = 2.0, 0.5
    images = [mean + sigma * rng.standard_normal((32, 32, 4)) for _ in range(64)]
    expected = sigma ** 2 / (mean ** 2 + 0.01)
    assert auto.noise_per_sample(images) == pytest.approx(expected, rel=0.05)


def test_the_walk_counts_single_scattering_as_one_vertex_and_more_bounces_as_more(tmp_path):
    _, _, scene = _scene(tmp_path, "medium", 16)
    single = auto.count_paths(scene, 0)
    assert set(np.unique(single.vertices)) <= {0, 1}  # a camera path's collision, or a miss
    full = auto.count_paths(scene, 256)
    assert full.coverage() == pytest.approx(single.coverage())  # the same camera collisions start both
    # At albedo 0.99 and 50 mean free paths a path scatters many times before it leaves.
    assert full.vertices_up_to(257) > 3 * single.vertices_up_to(1)
    assert full.shadow_steps > 0.0


def test_a_thin_cloud_is_path_traced(tmp_path):
    choice = _choose(tmp_path, "thin")
    pt, rpnn = choice.candidates
    assert rpnn.refused is None, rpnn.refused  # a real comparison, not a refusal
    assert choice.chosen.method == "path_trace" and choice.chosen.samples == 64
    assert rpnn.seconds > pt.seconds
    assert choice.reason.startswith("path tracing: predicted")


def test_a_dense_cloud_in_the_models_domain_gets_the_rpnn(tmp_path):
    # medium is 50 mean free paths across; x3 is 150, inside the training sizes (10-200).
    choice = _choose(tmp_path, "medium", density=75.0)
    assert choice.chosen.method == "rpnn", choice.reason
    assert choice.chosen.model is not None and choice.chosen.samples >= 1
    assert choice.reason.startswith("the RPNN: predicted")


@pytest.mark.parametrize("volume, problem", [
    ({"density": 75.0, "phase": {"type": "henyey_greenstein", "g": 0.97}}, "phase"),  # beyond every model's g
    # medium at density 250 is 350 mfp: the general model's measured error there is 11%.
    ({"density": 250.0, "phase": {"type": "henyey_greenstein", "g": 0.5}}, "known brightness error on this scene is 11%"),
    # 1050 mfp: beyond the held-out clouds it was measured on.
    ({"density": 750.0, "albedo": [1.0, 1.0, 1.0]}, "known brightness error on this scene is unmeasured"),
])
def test_the_rpnn_is_refused_outside_its_domain_with_the_reason(tmp_path, volume, problem):
    choice = _choose(tmp_path, "medium", **volume)
    rpnn = choice.candidates[1]
    assert choice.chosen.method == "path_trace"
    assert rpnn.refused is not None and problem in rpnn.refused
    assert rpnn.refused in choice.reason


def test_a_white_cloud_within_the_measured_sizes_is_weighed_not_refused(tmp_path):
    # 105 mfp at albedo 1.0: the general model's measured error up to 300 mfp is under 5%.
    choice = _choose(tmp_path, "medium", density=75.0, albedo=[1.0, 1.0, 1.0])
    rpnn = choice.candidates[1]
    assert rpnn.model is not None and rpnn.model.stem == "rpnn-general-k10-w64"
    assert rpnn.refused is None, rpnn.refused
    assert rpnn.seconds > 0.0


def test_the_measured_bias_is_the_next_measured_size_and_the_worse_lighting(monkeypatch):
    monkeypatch.setitem(auto.MEASURED_BRIGHTNESS_BIAS, "m", {
        "black sky": ((30.0, 0.01), (300.0, 0.04)), "sky": ((300.0, 0.02), (1000.0, 0.07))})
    assert auto.measured_bias("m", 10.0, sky=False)[0] == 0.01
    assert auto.measured_bias("m", 30.0, sky=False)[0] == 0.01
    assert auto.measured_bias("m", 31.0, sky=False)[0] == 0.04
    bias, basis = auto.measured_bias("m", 500.0, sky=False)
    assert bias == float("inf") and "up to 300 mfp" in basis and "500" in basis
    # Under a sky the sun's share is measured under a black sky: the worse of the two.
    assert auto.measured_bias("m", 100.0, sky=True) == (0.04, "m's measured 4.0% on held-out clouds of up to 300 mfp (black sky)")
    assert auto.measured_bias("m", 20.0, sky=True)[0] == 0.02
    assert auto.measured_bias("m", 500.0, sky=True)[0] == float("inf")  # the black-sky table ends at 300
    assert auto.measured_bias("rpnn-k7-w64", 100.0, sky=True) is None


def test_the_choice_is_reported_and_recorded_in_the_exr(tmp_path, capsys):
    path, _, _ = _scene(tmp_path, "thin", 16)
    data = json.loads(path.read_text())
    del data["render"]["method"]  # the format's default
    path.write_text(json.dumps(data))
    out = tmp_path / "auto.exr"
    assert main(["render", str(path), "-o", str(out), "--samples", "4", "--progress", "lines", "--threads", "2"]) == 0
    captured = capsys.readouterr()
    line = json.loads(captured.out.strip().splitlines()[-1])
    assert line["method"] == line["auto"]["method"] == "path_trace"  # auto is the default
    assert f"rpnn: auto: {line['auto']['reason']}" in captured.err
    events = [json.loads(x) for x in captured.err.splitlines() if x.startswith("{") and '"event": "auto"' in x]
    assert len(events) == 1 and events[0]["reason"] == line["auto"]["reason"]
    with OpenEXR.File(str(out)) as exr:
        assert json.loads(exr.header()["rpnn_auto"]) == line["auto"]


def test_a_broken_model_file_is_an_error_not_a_refusal(tmp_path, capsys):
    path, _, _ = _scene(tmp_path, "medium", 16)
    out = tmp_path / "auto.exr"
    code = main(["render", str(path), "-o", str(out), "--method", "auto", "--model", str(tmp_path / "none.safetensors"),
                 "--samples", "4", "--progress", "none"])
    assert code == 2 and "none.safetensors" in capsys.readouterr().err
    assert not out.exists()


def _counts(suns: int, survive: float = 1.0) -> auto.PathCounts:
    """Hand-made walk counts: 8 camera paths, 2 missing, with no shadow steps (so a path's
    cost does not depend on the suns and only the queries do)."""
    return auto.PathCounts(np.array([0, 0, 1, 1, 2, 3, 5, 8]), 0.0, suns, 0.0, survive)


def test_explicit_bounces_are_per_query_point_and_only_queries_are_per_light():
    per_query, fallback, paths = 50e-6, 0.25, 4

    def seconds(suns, sky=0):
        return auto.rpnn_seconds_per_sample(_counts(suns), 1, 2, sky, per_query, fallback, paths, 256)

    points = 4 / 8  # camera paths whose one explicit bounce collides: those with 2 or more vertices
    # A second sun adds one query per query point; the explicit bounce's ray and the
    # fallback paths (one per point, whichever light's descriptor was outside) stay.
    assert seconds(2) - seconds(1) == pytest.approx(points * per_query, rel=1e-9)
    # A lit sky adds SKY_DIRECTIONS queries per query point.
    assert seconds(1, sky=4) - seconds(1) == pytest.approx(4 * points * per_query, rel=1e-9)
    # The explicit bounce traces one ray per camera collision (6 of 8 paths).
    no_bounce = auto.rpnn_seconds_per_sample(_counts(1), 0, 2, 0, 0.0, 0.0, paths, 256)
    traced = 2 * (_counts(1).path_seconds(2) - _counts(1).path_seconds(1))
    bounce = auto.rpnn_seconds_per_sample(_counts(1), 1, 2, 0, 0.0, 0.0, paths, 256)
    assert bounce - no_bounce - traced == pytest.approx(auto.COST_PER_VERTEX * 6 / 8, rel=1e-9)


def test_explicit_bounce_counts_undo_the_walks_roulette():
    # The walk kept a path with probability 1/2 per scattering; the renderer's explicit
    # bounces do not roulette: of 2 paths past one vertex, 4 would have collided.
    counts = _counts(1, survive=0.5)
    assert counts.reaching(1) == pytest.approx(2 * counts.past(1))
    assert counts.explicit_rays(2) == pytest.approx(counts.past(0) + 2 * counts.past(1))


def test_a_lit_sky_adds_its_queries_to_the_rpnn_prediction(tmp_path):
    path, _, _ = _scene(tmp_path, "medium", 16, density=75.0)
    data = json.loads(path.read_text())
    data["sky"] = {"radiance": [0.3, 0.4, 0.6]}
    path.write_text(json.dumps(data))
    scene_file = load_scene_file(path)
    choice = auto.choose(scene_file, build_render_scene(scene_file), 64, scene_file.render.max_bounces,
                         explicit_bounces=0)
    from rpnn.neural.renderer import SKY_DIRECTIONS
    # At the camera ray's collision: one query for the sun and one per sky direction.
    assert choice.pilot["rpnn_queries_per_sample"] == pytest.approx(
        choice.pilot["coverage"] * (1 + SKY_DIRECTIONS), abs=1e-3)


def test_the_pilot_keeps_the_packed_sky(tmp_path):
    _, _, scene = _scene(tmp_path, "medium", 32)
    assert auto.pilot_scene(scene).packed_sky is scene.packed_sky  # not packed again


def test_the_path_tracers_sky_map_shadow_rays_are_counted(tmp_path):
    # The tracer samples a map at every vertex (a shadow ray), a uniform sky never.
    path, _, _ = _scene(tmp_path, "medium", 16)
    data = json.loads(path.read_text())
    write_exr(tmp_path / "sky.exr", np.ones((8, 16, 4)))
    data["version"], data["sky"] = 2, {"map": "sky.exr", "strength": 1.0}
    path.write_text(json.dumps(data))
    mapped = auto.count_paths(build_render_scene(load_scene_file(path)), 0)
    data["sky"] = {"radiance": [1.0, 1.0, 1.0]}
    path.write_text(json.dumps(data))
    uniform = auto.count_paths(build_render_scene(load_scene_file(path)), 0)
    assert uniform.sky_steps == 0.0
    assert mapped.sky_steps > 1.0  # ratio tracking out of a 50-mean-free-path cloud takes many steps
    assert mapped.steps_per_vertex() == pytest.approx(mapped.shadow_steps + mapped.sky_steps)
    assert mapped.path_seconds(1) > uniform.path_seconds(1)
