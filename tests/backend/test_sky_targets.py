"""`python -m rpnn.bench.sky_targets` (issue 23's targets): the lamps stand where the
maps' suns are, the Sky Texture lamp carries the disc's irradiance, and the bench runs
end to end at tiny settings (its machinery, not its numbers)."""

import json
import math

import numpy as np
import pytest

from rpnn.bench.sky_targets import LIGHTINGS, SKIES, SKY_TEXTURE_DISC, SKY_TEXTURE_NO_DISC, Skies, main, sun_of_maps
from rpnn.bench.generalization import case_scene
from rpnn.environment import EnvironmentMap, environment_radiance, pack_environment
from rpnn.image_io import read_exr


def test_the_committed_sky_texture_maps_differ_by_a_sun_disc_at_30_degrees():
    disc, no_disc = (read_exr(SKIES / name)[..., :3].astype(np.float64) for name in (SKY_TEXTURE_DISC,
                                                                                      SKY_TEXTURE_NO_DISC))
    assert disc.shape == (128, 256, 3) and (SKIES / SKY_TEXTURE_DISC).stat().st_size < 1 << 20
    differing = np.argwhere((disc != no_disc).any(-1))
    assert 1 <= len(differing) <= 4  # the disc (0.545 degrees) within a pixel or two of 1.4 degrees; the sky is equal
    toward, irradiance = sun_of_maps(disc, no_disc)
    assert math.degrees(math.asin(toward[2])) == pytest.approx(30.0, abs=1.0)
    # The disc's power against a direct sum over its pixels' solid angles (row centre sin theta).
    theta = (differing[:, 0] + 0.5) * math.pi / 128
    by_hand = sum((disc[r, c] - no_disc[r, c]) * (2 * math.pi / 256) * (math.pi / 128) * math.sin(t)
                  for (r, c), t in zip(differing, theta))
    np.testing.assert_allclose(irradiance, by_hand, rtol=1e-4)
    assert irradiance.min() > 10.0 * no_disc.mean()  # a sun, not a speck of noise


@pytest.mark.parametrize("lighting", ["sky_texture_sun", "hdri_sun"])
def test_a_lamp_comes_from_its_maps_sun_after_the_rotation(tmp_path, lighting):
    skies = Skies(SKIES, tmp_path)
    data = case_scene(0, tmp_path, 8, 0.9, {"type": "henyey_greenstein", "g": 0.857}, 30.0)
    own_toward = -np.asarray(data["suns"][0]["direction"])
    skies.light(data, lighting)
    sky, (lamp,) = data["sky"], data["suns"]
    pixels = read_exr(SKIES / SKY_TEXTURE_DISC if lighting.startswith("sky") else skies.painted)[..., :3]
    env = pack_environment(None, EnvironmentMap(pixels.astype(np.float64), sky["rotation"]))
    toward = -np.asarray(lamp["direction"])
    # Looked up through the map's rotation, the lamp's direction lands on the sun's pixel(s).
    assert max(environment_radiance(env, *toward)) >= 0.5 * pixels.max()
    # The map is turned so its sun has the azimuth of the cloud's own sun.
    assert math.atan2(toward[1], toward[0]) == pytest.approx(math.atan2(own_toward[1], own_toward[0]), abs=1e-9)
    without = dict(data, suns=[data["suns"][0]])
    skies.light(without, lighting.replace("_sun", "_disc" if lighting.startswith("sky") else ""))
    assert without["suns"] == []


@pytest.mark.bench
def test_the_bench_runs_six_lightings_and_the_sky_lights_the_references(tmp_path):
    main(["--out", str(tmp_path), "--resolution", "16", "--samples", "2", "--reference-samples", "8",
          "--noise-samples", "4", "--albedos", "1.0,0.9", "--sizes", "30", "--threads", "1"])
    result = json.loads((tmp_path / "sky_targets.json").read_text())
    rows = result["cases"]
    assert [(r["albedo"], r["lighting"]) for r in rows] == [(a, k) for a in (1.0, 0.9) for k in LIGHTINGS]
    assert all(r["size_mfp"] == 30.0 and r["cloud"] == 0 for r in rows)
    assert any("refused" not in r for r in rows)  # the shipped model renders albedo 1 (with a warning)
    for row in rows:
        if "refused" in row:
            assert row["refused"].strip()  # a refusal names its reason
            continue
        for metric in ("mean_ratio", "relmse", "flip"):
            assert math.isfinite(row[metric]), (row["case"], metric)
        assert isinstance(row["meets_targets"], bool)
    for row in rows:
        if row["lighting"] in ("uniform_sky", "sky_texture_disc", "hdri"):  # no sun lamp: the sky alone lights it
            assert row["suns"] == [] and row["sky"] != {"radiance": [0.0, 0.0, 0.0]}
            assert min(row["reference_cloud_mean"]) > 0.01, row["case"]
        else:
            assert len(row["suns"]) == 1
    # A white cloud under a uniform sky alone is as bright as the sky (nothing is absorbed).
    white = next(r for r in rows if r["albedo"] == 1.0 and r["lighting"] == "uniform_sky")
    np.testing.assert_allclose(white["reference_cloud_mean"], [0.3, 0.4, 0.6], rtol=1e-3)


@pytest.mark.bench
def test_the_generalization_bench_runs_every_case_and_keeps_its_references(tmp_path):
    from rpnn.bench import generalization

    common = ["--out", str(tmp_path), "--clouds", "1", "--resolution", "12", "--samples", "2",
              "--reference-samples", "4", "--noise-samples", "2", "--threads", "1"]
    generalization.main([*common, "--references-only"])
    rows = json.loads((tmp_path / "generalization.json").read_text())["cases"]
    assert len(rows) == len(generalization.CASES) and all(r["skipped"] == "references only" for r in rows)
    kept = sorted(p.name for p in tmp_path.glob("*_reference_*.exr"))
    assert len(kept) == 2 * len(generalization.CASES)  # delta-tracked frame and forced halo per case
    generalization.main(common)
    rows = json.loads((tmp_path / "generalization.json").read_text())["cases"]
    assert sorted(p.name for p in tmp_path.glob("*_reference_*.exr")) == kept  # reused, not remade
    assert [(r["albedo"], r["phase"], r["size_mfp"]) for r in rows] == generalization.CASES
    for row in rows:
        if "refused" in row:
            assert row["refused"].strip()
        else:
            assert all(math.isfinite(row[m]) for m in ("mean_ratio", "relmse", "flip")), row["case"]


@pytest.mark.bench
def test_the_bench_runs_only_the_lightings_asked_for(tmp_path):
    main(["--out", str(tmp_path), "--resolution", "12", "--samples", "2", "--reference-samples", "4",
          "--noise-samples", "2", "--albedos", "0.9", "--sizes", "30", "--threads", "1",
          "--lightings", "sky_texture_sun,uniform_sky"])
    rows = json.loads((tmp_path / "sky_targets.json").read_text())["cases"]
    assert [r["lighting"] for r in rows] == ["sky_texture_sun", "uniform_sky"]


def test_an_unknown_lighting_is_refused_with_the_choices(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--lightings", "sky_texture_disc,sunset"])
    assert exit_info.value.code == 2
    message = capsys.readouterr().err
    assert "unknown lighting sunset" in message and ",".join(LIGHTINGS) in message
