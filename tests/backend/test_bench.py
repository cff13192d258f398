"""The benchmark scenes and `rpnn bench chart` (tiny settings: the chart's machinery,
not its numbers)."""

import csv
import json
import math

import numpy as np
import pytest

from rpnn.bench.chart import BUNDLED, _speedup, grid_digest, scene_entry, summary_table, sweep_scenes
from rpnn.bench.common import cached_reference, converged_rung, reference_noise
from rpnn.bench.rpnn import converged_reference, flip_noise_free, halo_brightness, reference_noise_flip, summarize
from rpnn.bench.flicker import frame_scene, temporal_noise
from rpnn.bench.scenes import SCENES, max_optical_depth, write_benchmark_scenes
from rpnn.cli import main
from rpnn.compare import flip_exposures, hdr_flip
from rpnn.render import RenderResult, render_path_traced
from rpnn.neural.catalogue import MODELS
from rpnn.neural.plan import pixels_to_force
from rpnn.scene.build import build_render_scene
from rpnn.scene.format import load_scene_file
from rpnn.tracing.image import DELTA_TRACKED, FORCED
from rpnn.volume.procedural import CloudShape, cumulus
from rpnn.volume.vdb import read_float_grid, write_float_grid
from scenes import box_matrix, perspective_camera, scene_dict, write_grid, write_scene


def test_bundled_benchmark_scenes_are_what_the_generator_writes(tmp_path):
    written = write_benchmark_scenes(tmp_path)
    assert sorted(p.name for p in written) == sorted(p.name for p in BUNDLED.glob("*.json"))
    for path in written:
        assert json.loads(path.read_text()) == json.loads((BUNDLED / path.name).read_text())
        load_scene_file(BUNDLED / path.name)  # valid
    for grid in ("cumulus", "box"):
        fresh = read_float_grid(tmp_path / f"{grid}.vdb", "density")
        bundled = read_float_grid(BUNDLED / f"{grid}.vdb", "density")
        np.testing.assert_allclose(fresh.values, bundled.values, atol=0.01)  # torch upsampling is not bit-exact


def test_the_dense_scene_has_optical_depth_above_200():
    grid, size_mfp, _, _ = SCENES["dense"]
    values = read_float_grid(BUNDLED / f"{grid}.vdb", "density").values
    assert max_optical_depth(values, size_mfp / 2.0) >= 200


@pytest.mark.bench
def test_chart_end_to_end(tmp_path, capsys):
    out = tmp_path / "chart"
    args = ["bench", "chart", "--scenes", str(BUNDLED / "medium.json"), "--resolution", "12",
            "--reference-samples", "64", "--pt-ladder", "1,4", "--cycles-ladder", "1,2", "--rpnn-ladder", "1,2",
            "--models", str(MODELS / "rpnn-k5-w64.safetensors"), "--threads", "2", "--out", str(out),
            "--cycles-voxel-thickness", "0.5"]  # the cloud has 0.78: Cycles gets its grid refined 2x
    assert main(args) == 0
    with open(out / "chart.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["label"] for r in rows} == {"path tracer", "path tracer + OIDN", "Cycles", "Cycles + OIDN",
                                          "Cycles + OIDN, adaptive", "RPNN rpnn-k5-w64", "RPNN default + OIDN",
                                          "RPNN default, no fallback", "Auto", "Auto + OIDN"}
    assert all(float(r["relmse"]) > 0 and 0 < float(r["flip"]) < 1 for r in rows)
    summary = json.loads((out / "chart.json").read_text())["scenes"][0]
    assert summary["default_model"] == "rpnn-k5-w64"
    assert summary["cycles_grid_refinement"] == [2] and 0.3 < summary["cycles_voxel_thickness"][0] <= 0.5
    for metric in ("relmse", "flip"):
        entry = summary[metric]
        assert entry["spp"] in (1, 2) and entry["rpnn"] > 0
        for key in ("speedup_vs_path_tracer", "speedup_vs_cycles"):
            speedup = entry[key]
            assert speedup["kind"] in ("interpolated", "extrapolated", "at least", "not reached")
            assert speedup["value"] is None or (math.isfinite(speedup["value"]) and speedup["value"] > 0)
    assert set(summary["lowest_error"]) == {r["label"] for r in rows}
    table = (out / "chart.md").read_text()
    (out / "chart.md").unlink()
    assert main(["bench", "chart", "--resummarize", "--out", str(out)]) == 0
    assert (out / "chart.md").read_text() == table  # the summary follows from chart.csv alone
    assert (out / "medium.png").read_bytes()[:4] == b"\x89PNG" and (out / "chart.png").read_bytes()[:4] == b"\x89PNG"
    assert "| medium |" in (out / "chart.md").read_text() and "- medium: refined 2x" in table
    # The converged reference is cached by scene and sample count.
    reference = next(out.glob("medium_reference_*.exr"))
    stamp = reference.stat().st_mtime_ns
    assert main(args) == 0
    assert reference.stat().st_mtime_ns == stamp


def test_temporal_noise_measures_per_frame_noise_not_smooth_motion():
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 1.0, 9)[:, None, None, None]
    smooth = np.broadcast_to(0.5 + 0.3 * t, (9, 8, 8, 3))  # linear change: second differences vanish
    assert temporal_noise(smooth) < 1e-12
    noisy = smooth + rng.normal(0.0, 0.05, smooth.shape)
    expected = np.mean(0.05 ** 2 / (smooth ** 2 + 0.01))
    assert temporal_noise(noisy) == pytest.approx(expected, rel=0.15)


def test_frames_turn_the_sun_or_the_camera():
    data = json.loads((BUNDLED / "medium.json").read_text())
    sun = frame_scene(data, "sun", 3, 30.0)
    assert sun["camera"] == data["camera"]
    turned = np.asarray(sun["suns"][0]["direction"])
    original = np.asarray(data["suns"][0]["direction"])
    assert turned[2] == pytest.approx(original[2])
    assert math.degrees(math.atan2(turned[1], turned[0]) - math.atan2(original[1], original[0])) % 360 == \
        pytest.approx(90.0)
    camera = frame_scene(data, "camera", 1, 90.0)
    assert camera["suns"] == data["suns"]
    np.testing.assert_allclose(np.asarray(camera["camera"]["camera_to_world"])[:3, 3], [3.0, 0.0, 0.0], atol=1e-12)


@pytest.mark.bench
def test_flicker_bench_end_to_end(tmp_path):
    out = tmp_path / "flicker"
    assert main(["bench", "flicker", "--resolution", "12", "--frames", "3", "--rpnn-samples", "2",
                 "--calibration-samples", "2", "--reference-samples", "8", "--threads", "2", "--out", str(out)]) == 0
    summary = json.loads((out / "flicker.json").read_text())
    for sequence in ("sun", "camera"):
        entry = summary["sequences"][sequence]
        assert entry["RPNN"]["temporal_noise"] > 0 and entry["path_tracer_over_rpnn"] > 0
    with open(out / "flicker.csv") as f:
        assert len(list(csv.DictReader(f))) == 2 * 3 * 3  # sequences x frames x methods


def test_speedup_interpolates_extrapolates_or_bounds():
    pt = [dict(seconds=1.0, relmse=0.1, flip=0.3), dict(seconds=4.0, relmse=0.025, flip=0.2)]
    inside = _speedup(dict(seconds=0.5, relmse=0.05, flip=0.25), pt, "relmse")
    assert inside["kind"] == "interpolated" and inside["value"] == pytest.approx(4.0)  # PT needs 2 s
    beyond = _speedup(dict(seconds=0.5, relmse=0.0125, flip=0.1), pt, "relmse")
    assert beyond["kind"] == "extrapolated" and beyond["value"] == pytest.approx(16.0)  # 8 s along 1/time
    assert _speedup(dict(seconds=0.5, relmse=0.0125, flip=0.1), pt, "flip") == {"value": 8.0, "kind": "at least"}
    flat = [dict(seconds=1.0, relmse=0.1, flip=0.3), dict(seconds=4.0, relmse=0.09, flip=0.3)]
    assert _speedup(dict(seconds=0.5, relmse=0.01, flip=0.1), flat, "relmse")["kind"] == "not reached"


def test_reference_noise_from_the_path_tracers_ladder():
    # Against a reference of N spp a rung's relMSE is c/spp + c/N (its noise and the reference's).
    rows = [dict(spp=spp, relmse=0.5 / spp + 0.5 / 1000) for spp in (10, 100, 1000)]
    assert reference_noise(rows, 1000) == pytest.approx(0.0005)


def test_chart_speedups_are_taken_against_the_noise_free_image():
    # Path tracer: per-sample variance 1 against a 1000-spp reference, which adds relMSE 0.001.
    pt = [dict(scene="s", label="path tracer", spp=10, seconds=1.0, relmse=0.101, flip=0.3),
          dict(scene="s", label="path tracer", spp=100, seconds=10.0, relmse=0.011, flip=0.2)]

    def rpnn(errors):
        return [dict(scene="s", label="RPNN m", spp=spp, seconds=0.1 * spp, relmse=e, flip=0.1, fallback_fraction=0.0)
                for spp, e in zip((1, 2, 4), errors)]

    entry = scene_entry(pt + rpnn((0.004, 0.00325, 0.003)), "s", "m", 1000, {})
    assert entry["reference_noise_relmse"] == pytest.approx(0.001)
    # As measured the curve has flattened at 2 spp (0.00325 within 10% of 0.003); without the
    # reference's noise it is still falling there (0.00225 against 0.002), so 4 spp.
    measured, noise_free = entry["relmse_as_measured"], entry["relmse"]
    assert measured["spp"] == 2 and noise_free["spp"] == 4
    assert noise_free["rpnn"] == pytest.approx(0.002) and noise_free["resolved"]
    # The path tracer's noise-free error at 100 spp is 0.01: 0.002 takes it 50 s (relMSE x time constant).
    assert noise_free["speedup_vs_path_tracer"] == {"value": pytest.approx(50.0 / 0.4), "kind": "extrapolated"}
    assert measured["speedup_vs_path_tracer"]["value"] == pytest.approx(0.011 * 10.0 / 0.00325 / 0.2)
    assert "| 0.0020 (4, 0.4 s) | ~125× / — (~169× / —) |" in summary_table({"scenes": [entry]})
    # An error below a quarter of the reference's noise cannot be resolved: held there, a lower bound.
    unresolved = scene_entry(pt + rpnn((0.004, 0.0011, 0.0011)), "s", "m", 1000, {})
    assert unresolved["relmse"]["spp"] == 2 and not unresolved["relmse"]["resolved"]
    assert unresolved["relmse"]["rpnn"] == pytest.approx(0.00025)
    assert "| ≤ 0.0002 (2, 0.2 s) | ≥ 2000× / — (~500× / —) |" in summary_table({"scenes": [unresolved]})


def test_converged_rung_is_where_more_samples_stop_paying_off():
    series = [dict(spp=1, relmse=0.1), dict(spp=2, relmse=0.0105), dict(spp=4, relmse=0.0100),
              dict(spp=8, relmse=0.0101)]
    assert converged_rung(series, "relmse")["spp"] == 2


def test_references_are_kept_and_continued_to_more_samples(tmp_path):
    calls = []

    def render(samples, previous):
        """An image whose value is its sample count; a continuation checks it got the
        image it continues."""
        if previous is not None:
            image, done = previous
            assert np.all(image == done)
        calls.append((samples, None if previous is None else previous[1]))
        return RenderResult(np.full((2, 3, 4), samples, np.float32), 1.5, 0)

    image, seconds = cached_reference({"scene": 1}, 4, render, tmp_path, "x")
    assert seconds == 1.5 and image[0, 0, 0] == 4
    assert cached_reference({"scene": 1}, 4, render, tmp_path, "x")[1] == 1.5  # kept: not rendered again
    cached_reference({"scene": 1}, 8, render, tmp_path, "x")
    image, seconds = cached_reference({"scene": 1}, 16, render, tmp_path, "x")  # continues the largest, 8
    assert image[0, 0, 0] == 16 and seconds == 4.5  # all three renders' time
    cached_reference({"scene": 2}, 16, render, tmp_path, "x")  # another scene starts from nothing
    assert calls == [(4, None), (8, 4), (16, 8), (16, None)]
    # A reference kept without its time still serves, and what builds on it has no time.
    for seconds_file in tmp_path.glob("x_reference_*_16spp.seconds"):
        seconds_file.unlink()
    assert cached_reference({"scene": 1}, 16, render, tmp_path, "x")[1] is None
    assert cached_reference({"scene": 1}, 32, render, tmp_path, "x")[1] is None


def test_the_reference_is_the_path_tracer_forced_where_a_pilot_ray_missed(tmp_path):
    values = cumulus(CloudShape(resolution=32, noise_octaves=3), seed=5)
    data = scene_dict(str(write_grid(tmp_path, values)), box_matrix(2.0, 32), density=40.0,
                      camera=perspective_camera((0, -4.5, 0), (24, 18), focal_length_mm=80.0))
    scene = build_render_scene(load_scene_file(write_scene(tmp_path, data)))
    out = tmp_path / "out"
    out.mkdir()
    reference, seconds = converged_reference(scene, {"scene": 1}, 16, 3, out, "x")
    halo = pixels_to_force(scene, 3)
    assert 0 < halo.sum() < halo.size
    both = render_path_traced(scene, 16, 3, 256, estimators=np.where(halo, FORCED, DELTA_TRACKED).astype(np.int8))
    np.testing.assert_array_equal(reference, both.rgba)
    delta = render_path_traced(scene, 16, 3, 256).rgba
    assert not np.array_equal(reference[halo], delta[halo])
    assert seconds > 0 and (out / "x_reference.png").exists()
    kept = sorted(p.name for p in out.glob("*.exr"))
    assert len(kept) == 2  # the delta-tracked frame and the forced halo, each kept for the next run
    again, _ = converged_reference(scene, {"scene": 1}, 16, 3, out, "x")
    np.testing.assert_array_equal(again, reference)
    assert sorted(p.name for p in out.glob("*.exr")) == kept


def test_reference_noise_flip_grows_with_the_noise_and_vanishes_without():
    rng = np.random.default_rng(0)
    signal = np.ones((32, 32, 4), np.float32)
    signal[..., :3] = np.linspace(0.1, 1.0, 32)[None, :, None]
    reference = signal.copy()
    path_traced = signal.copy()
    path_traced[..., :3] *= 1 + 0.5 * rng.standard_normal((32, 32, 1))
    assert reference_noise_flip(signal, reference, 16, reference, 1024) == 0.0
    floors = [reference_noise_flip(signal, path_traced, 16, reference, n) for n in (64, 1024, 16384)]
    assert floors[0] > floors[1] > floors[2] > 0


def test_flip_noise_free_removes_most_of_the_reference_noise():
    # A smooth truth, an image with a 3% or 8% banded error, a reference with 10% noise and
    # an independent path-traced image with 64x the reference's variance (256 vs 16384 spp).
    n = 64
    truth = np.ones((n, n, 4), np.float32)
    truth[..., :3] = 0.2 + 0.8 * np.linspace(0, 1, n)[None, :, None] * np.linspace(0.3, 1, n)[:, None, None]
    for amplitude in (0.03, 0.08):
        image = truth.copy()
        image[..., :3] *= 1 + amplitude * np.sin(np.arange(n) / 3.0)[:, None, None]
        exact = hdr_flip(image, truth)
        for seed in range(3):
            rng = np.random.default_rng(seed)
            reference, path_traced = truth.copy(), truth.copy()
            reference[..., :3] *= 1 + 0.1 * rng.standard_normal((n, n, 1))
            path_traced[..., :3] *= 1 + 0.8 * rng.standard_normal((n, n, 1))
            measured = hdr_flip(image, reference)
            estimate = flip_noise_free(image, reference, 16384, path_traced, 256)
            assert measured > exact + 0.005  # the noisy reference inflates FLIP
            assert abs(estimate - exact) < 0.7 * (measured - exact)
    # No reference noise to remove (the independent image equals the reference): unchanged.
    assert flip_noise_free(image, truth, 16384, truth, 256) == pytest.approx(hdr_flip(image, truth), abs=1e-6)


def test_halo_brightness_sees_only_the_thin_halo():
    reference = np.zeros((8, 8, 4), np.float32)
    reference[:4, :, :3], reference[:4, :, 3] = 1.0, 1.0  # the cloud
    reference[4:6, :, :3], reference[4:6, :, 3] = 0.02, 0.005  # its halo; rows 6-7 empty
    image = reference.copy()
    image[:4, :, :3] = 3.0  # the cloud wrong does not count
    image[4:6, :, :3] *= 1.5
    assert halo_brightness(image, reference) == pytest.approx(1.5)
    image[6:, :, :3] = 0.01  # light where the reference has none counts too
    assert halo_brightness(image, reference) == pytest.approx(1.5 + 0.01 * 16 / (0.02 * 16))
    assert np.isnan(halo_brightness(image, np.zeros_like(reference)))


@pytest.mark.bench
def test_bench_rpnn_end_to_end(tmp_path, capsys):
    out = tmp_path / "rpnn"
    args = ["bench", "rpnn", "--models", str(MODELS / "rpnn-k5-w64.safetensors"), "--clouds", "1",
            "--generators", "cumulus", "--albedos", "0.99",
            "--resolution", "12", "--reference-samples", "16", "--ladder", "1,2", "--pt-ladder", "2,4",
            "--threads", "2", "--out", str(out)]
    assert main(args) == 0
    summary = json.loads((out / "bench_rpnn.json").read_text())
    model = summary["models"][0]
    assert summary["default"] == "rpnn-k5-w64" and model["spp"] in (1, 2) and model["lowest_flip_spp"] in (1, 2)
    assert model["mean_lowest_flip"] <= model["mean_flip"] and model["speedup_vs_path_tracer_at_equal_error"] > 0
    assert 0 < summary["clouds"][0]["reference_noise_flip"] < model["mean_lowest_flip"]
    # Taking the reference's noise away can only lower FLIP (zero where it is all noise).
    assert model["lowest_flip_noise_free_per_cloud"] == [model["mean_lowest_flip_noise_free"]]
    assert 0.0 <= model["mean_lowest_flip_noise_free"] < model["mean_lowest_flip"]
    assert len(model["halo_brightness_per_cloud"]) == 1
    noise = summary["clouds"][0]["reference_noise_relmse"]
    assert model["mean_relmse_without_reference_noise"] == pytest.approx(max(model["mean_relmse"] - noise, 0.0))
    # The reference is kept and reused by the next run into the same folder (also one
    # kept without its render time, as the committed 16384-spp one is).
    # The second run renders with one explicit bounce: another RPNN image, same reference.
    reference = next(out.glob("validation_0_reference_*.exr"))
    stamp = reference.stat().st_mtime_ns
    reference.with_suffix(".seconds").unlink()
    first = _rpnn_errors(out / "bench_rpnn.csv")
    capsys.readouterr()
    assert main(args + ["--explicit-bounces", "1"]) == 0
    assert reference.stat().st_mtime_ns == stamp and "render time not kept" in capsys.readouterr().out
    assert summary["explicit_bounces"] == 0
    assert json.loads((out / "bench_rpnn.json").read_text())["explicit_bounces"] == 1
    assert _rpnn_errors(out / "bench_rpnn.csv") != first


@pytest.mark.bench
def test_bench_rpnn_reports_each_generator_and_albedo(tmp_path, capsys):
    out = tmp_path / "rpnn"
    assert main(["bench", "rpnn", "--models", str(MODELS / "rpnn-k5-w64.safetensors"), "--clouds", "1",
                 "--generators", "stratus,noise", "--albedos", "0.99,1", "--resolution", "8",
                 "--reference-samples", "8", "--ladder", "1,2", "--pt-ladder", "2,4", "--threads", "2",
                 "--out", str(out)]) == 0
    summary = json.loads((out / "bench_rpnn.json").read_text())
    assert [(c["generator"], c["albedo"], c["held_out"]) for c in summary["clouds"]] == [
        ("stratus", 0.99, False), ("stratus", 1.0, False), ("noise", 0.99, True), ("noise", 1.0, True)]
    groups = summary["models"][0]["per_generator"]
    assert [(g["generator"], g["albedo"], g["held_out"]) for g in groups] == [
        (c["generator"], c["albedo"], c["held_out"]) for c in summary["clouds"]]
    assert all(0.0 < g["mean_brightness"] < 10.0 for g in groups)
    printed = capsys.readouterr().out
    assert "noise (held out)" in printed and "validation_noise_0_albedo_1" in printed


@pytest.mark.bench
@pytest.mark.parametrize("slow_pass", [0, 1])
def test_bench_rpnn_times_the_path_tracer_before_and_after_and_keeps_the_faster(tmp_path, monkeypatch, slow_pass):
    import rpnn.bench.rpnn as bench

    render = bench.render_path_traced
    calls: dict[tuple[int, int], int] = {}

    def timed(scene, samples, seed, *args, **kwargs):
        result = render(scene, samples, seed, *args, **kwargs)
        seen = calls[samples, seed] = calls.get((samples, seed), 0) + 1
        result.seconds = 100.0 if seen - 1 == slow_pass else 1.0  # one pass in a slow spell
        return result

    monkeypatch.setattr(bench, "render_path_traced", timed)
    out = tmp_path / "rpnn"
    assert main(["bench", "rpnn", "--models", str(MODELS / "rpnn-k5-w64.safetensors"), "--clouds", "1",
                 "--generators", "cumulus", "--albedos", "0.99",
                 "--resolution", "12", "--reference-samples", "16", "--ladder", "1", "--pt-ladder", "2,4",
                 "--threads", "2", "--out", str(out)]) == 0
    assert calls[2, 0] == calls[4, 0] == 2
    with open(out / "bench_rpnn.csv", newline="") as f:
        assert [float(r["seconds"]) for r in csv.DictReader(f) if not r["model"]] == [1.0, 1.0]


def _rpnn_errors(path):
    with open(path, newline="") as f:
        return [row["relmse"] for row in csv.DictReader(f) if row["model"]]


def _summary_rows(flips: list[float], relmse: float = 0.002) -> list[dict]:
    """One model converged at its only rung on each cloud, with FLIP flips[i] on cloud i,
    and a path tracer rung per cloud."""
    rows = []
    for index, flip in enumerate(flips):
        common = dict(scene=f"validation_{index}", flip_noise_free=flip, halo_brightness=1.0, relmse_cloud=relmse,
                      flip_cloud=flip, flip_cloud_exposures=flip, coverage=0.5, brightness=1.0)
        rows.append(dict(common, label="path tracer", model="", weights=0, spp=16, seconds=10.0, relmse=0.1, flip=0.2))
        rows.append(dict(common, label="RPNN m", model="m", weights=1000, spp=4, seconds=1.0, relmse=relmse, flip=flip))
    return rows


def _clouds(count: int, noise: float = 0.0, generators=("cumulus",) * 2, albedos=(0.99,) * 2) -> list[dict]:
    return [{"scene": f"validation_{i}", "generator": generators[i], "albedo": albedos[i],
             "reference_noise_relmse": noise} for i in range(count)]


def test_targets_are_met_on_every_cloud_not_on_average():
    clouds = _clouds(2)
    assert summarize(_summary_rows([0.04, 0.049]), clouds, ["m"], 0)["models"][0]["meets_targets"]
    # A mean of 0.045 with one cloud at 0.06 misses, and so does one cloud's relMSE above 0.01.
    missing = summarize(_summary_rows([0.03, 0.06]), clouds, ["m"], 0)
    assert not missing["models"][0]["meets_targets"] and missing["models"][0]["mean_lowest_flip"] < 0.05
    assert missing["default_reason"].startswith("no model meets")
    rows = _summary_rows([0.03, 0.04])
    rows[-1]["relmse"] = 0.015
    assert not summarize(rows, clouds, ["m"], 1)["models"][0]["meets_targets"]


def test_the_summary_reports_each_generator_and_albedo_and_the_refused_clouds():
    rows = _summary_rows([0.03, 0.06, 0.04])
    rows[3]["brightness"] = 0.9  # the held-out cloud at albedo 1.0 (model m) comes out dark
    rows = [r for r in rows if not (r["scene"] == "validation_2" and r["model"] == "m")]  # refused
    clouds = _clouds(3, generators=("cumulus", "noise", "noise"), albedos=(0.99, 1.0, 0.99))
    model = summarize(rows, clouds, ["m"], 0)["models"][0]
    assert model["refused"] == ["validation_2"] and model["clouds_rendered"] == ["validation_0", "validation_1"]
    groups = {(g["generator"], g["albedo"]): g for g in model["per_generator"]}
    assert set(groups) == {("cumulus", 0.99), ("noise", 1.0)}
    assert groups["noise", 1.0]["held_out"] and not groups["cumulus", 0.99]["held_out"]
    assert groups["cumulus", 0.99]["meets_targets"] and not groups["noise", 1.0]["meets_targets"]
    assert groups["noise", 1.0]["max_lowest_flip"] == 0.06 and groups["noise", 1.0]["mean_brightness"] == 0.9


def _speed_rows(rpnn_errors: list[float], noise: float) -> list[dict]:
    """One cloud: a path tracer whose error against the noise-free image is 1 / seconds,
    and an RPNN ladder (1 s, 4 s, ...) with the given errors; every relMSE as measured
    against a reference with `noise`."""
    common = dict(scene="validation_0", flip=0.04, flip_noise_free=0.04, halo_brightness=1.0, relmse_cloud=0.0,
                  flip_cloud=0.04, flip_cloud_exposures=0.03, coverage=0.5, brightness=1.0)
    rows = [dict(common, label="path tracer", model="", weights=0, spp=spp, seconds=seconds,
                 relmse=1.0 / seconds + noise) for spp, seconds in ((64, 10.0), (256, 40.0))]
    rows += [dict(common, label="RPNN m", model="m", weights=1000, spp=4 ** (i + 1), seconds=4.0 ** i,
                  relmse=error + noise) for i, error in enumerate(rpnn_errors)]
    return rows


def test_speedup_compares_errors_against_the_noise_free_image():
    noise = 0.001
    clouds = _clouds(1, noise)
    model = summarize(_speed_rows([0.003, 0.001], noise), clouds, ["m"], 0)["models"][0]
    # Converged at 4 s with an error of 0.001: the path tracer needs 1000 s for that.
    assert model["spp"] == 16 and not model["speedup_is_lower_bound"]
    assert model["speedup_vs_path_tracer_at_equal_error"] == pytest.approx(250.0)
    # At the measured 0.002 the reference's noise would be counted as the RPNN's error.
    assert model["speedup_at_equal_measured_error"] == pytest.approx((1.01 + 1.04) / 2 / 0.002 / 4.0)
    # An error far below the reference's noise is not resolved: held at a quarter of it.
    unresolved = summarize(_speed_rows([0.003, 0.00001], noise), clouds, ["m"], 0)["models"][0]
    assert unresolved["speedup_is_lower_bound"]
    assert unresolved["speedup_vs_path_tracer_at_equal_error"] == pytest.approx(1.0 / (0.25 * noise) / 4.0)


def test_flip_exposures_from_the_clouds_pixels_ignore_the_black_sky():
    # A lit blob on a black frame (three quarters black: the median is zero). By default
    # HDR-FLIP's exposure range then reaches far up and a faint haze of 1e-6 in the sky,
    # invisible at any sensible exposure, counts; with the range taken from the blob's
    # pixels it does not, while an error on the blob counts either way.
    rng = np.random.default_rng(3)
    reference = np.zeros((32, 32, 3), dtype=np.float32)
    blob = np.zeros((32, 32), dtype=bool)
    blob[8:24, 8:24] = True
    reference[blob] = rng.uniform(0.1, 0.5, (blob.sum(), 1))
    exposures = flip_exposures(reference, blob)
    assert exposures["stopExposure"] < 6.0
    haze = reference.copy()
    haze[~blob] = rng.uniform(0.0, 2e-6, ((~blob).sum(), 1))
    assert hdr_flip(haze, reference) > 0.05
    assert hdr_flip(haze, reference, exposures=exposures) < 1e-3
    darker = reference * np.where(blob, 0.8, 1.0)[..., None].astype(np.float32)
    assert hdr_flip(darker, reference, exposures=exposures) > 0.01
    assert hdr_flip(darker, reference, mask=blob, exposures=exposures) > 0.04


def test_a_grid_written_again_keeps_its_reference_key(tmp_path):
    """The sweep writes its VDBs afresh each run, and OpenVDB puts a new UUID in every
    file: the reference key hashes the grid, so a rerun finds the kept reference."""
    first, second = tmp_path / "a", tmp_path / "b"
    first.mkdir(), second.mkdir()
    digests = []
    for folder in (first, second):
        data = json.loads(sweep_scenes(folder, 8)[0].read_text())
        path = data["volumes"][0]["vdb"]
        digests.append(grid_digest(path, "density"))
    assert (first / "validation_cumulus_0.vdb").read_bytes() != (second / "validation_cumulus_0.vdb").read_bytes()
    assert digests[0] == digests[1]
    grid = read_float_grid(first / "validation_cumulus_0.vdb", "density")
    write_float_grid(tmp_path / "other.vdb", "density", grid.values * 1.01, index_min=grid.index_min)
    assert grid_digest(tmp_path / "other.vdb", "density") != digests[0]
