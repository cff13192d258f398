"""The OpenImageDenoise post-process (rpnn.denoise) and `rpnn render --denoise`."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import OpenEXR
import pytest

from rpnn.bench.common import scene_copy
from rpnn.cli import main
from rpnn.compare import hdr_flip
from rpnn.denoise import GUIDE, _oidn, albedo_guide, denoise_rgba, normal_guide, prefiltered_coverage
from rpnn.errors import RpnnError
from rpnn.image_io import read_exr

MEDIUM = Path(__file__).parents[2] / "samples" / "bench" / "medium.json"


def test_denoises_a_small_image_and_keeps_alpha():
    rng = np.random.default_rng(0)
    rgba = rng.uniform(0.0, 2.0, (12, 20, 4)).astype(np.float32)
    out = denoise_rgba(rgba, [0.9, 0.8, 0.7])
    assert out.shape == rgba.shape and out.dtype == np.float32
    assert np.isfinite(out).all() and (out >= 0).all()
    np.testing.assert_array_equal(out[..., 3], rgba[..., 3])
    assert np.abs(out[..., :3] - rgba[..., :3]).max() > 0.1  # it filtered


@pytest.mark.parametrize("guided", [False, True])
def test_flat_field_plus_noise_keeps_its_mean_and_loses_its_noise(guided):
    rng = np.random.default_rng(1)
    level = np.array([0.8, 0.5, 0.3], dtype=np.float32)
    # Zero-mean uniform noise that keeps every value positive (clipping would shift the mean).
    noise = rng.uniform(-0.25, 0.25, (64, 64, 3)).astype(np.float32) * level
    rgba = np.concatenate([level + noise, np.ones((64, 64, 1), np.float32)], axis=-1)
    out = denoise_rgba(rgba, [0.99] * 3 if guided else None)
    means = out[..., :3].reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(means, rgba[..., :3].reshape(-1, 3).mean(axis=0), rtol=0.01)
    np.testing.assert_allclose(means, level, rtol=0.01)
    assert np.all(out[..., :3].reshape(-1, 3).std(axis=0) < rgba[..., :3].reshape(-1, 3).std(axis=0) / 4)


def test_guides_are_coverage_times_albedo_and_times_the_view_direction():
    coverage = np.array([[0.0, 0.5], [1.0, 0.25]], np.float32)[..., None]
    albedo = albedo_guide(coverage, [1.0, 0.5, 0.2])
    np.testing.assert_allclose(albedo[0, 1], [0.5, 0.25, 0.1])
    assert albedo.shape == (2, 2, 3) and not albedo[0, 0].any()
    normal = normal_guide(coverage)
    np.testing.assert_allclose(normal[..., 2], -coverage[..., 0])  # camera space, towards the camera
    assert not normal[..., :2].any()


def test_prefiltered_coverage_is_clipped_alpha_with_less_noise():
    truth, noisy = _noisy_disc()
    noisy[0, 0, 3] = 1.7  # alpha above 1 (a renderer's rounding) is full coverage
    coverage = prefiltered_coverage(noisy)
    assert coverage.shape == (96, 96, 1) and 0.0 <= coverage.min() and coverage.max() <= 1.0
    edge = (truth[..., 3] > 0.0) & (truth[..., 3] < 1.0)
    assert (np.abs(coverage[..., 0] - truth[..., 3])[edge].mean()
            < 0.8 * np.abs(noisy[..., 3] - truth[..., 3])[edge].mean())


def _noisy_disc(spp: int = 4, n: int = 96):
    """A shaded disc with a lumpy edge (the truth, RGBA) and a render of it at `spp`:
    binomial coverage at the edge, gamma-distributed radiance noise."""
    rng = np.random.default_rng(3)
    sub = 8
    ys, xs = (np.mgrid[0:n * sub, 0:n * sub] + 0.5) / sub
    inside = np.hypot(xs - n / 2, ys - n / 2) < 30 + 4 * np.sin(7 * np.arctan2(ys - n / 2, xs - n / 2))
    coverage = inside.reshape(n, sub, n, sub).mean(axis=(1, 3))
    x = np.arange(n) + 0.5
    shade = (0.4 + 0.6 * np.clip((x - n / 2) / 40 + 0.5, 0, 1))[None, :, None] * np.array([1.0, 0.95, 0.9])
    truth = np.concatenate([coverage[..., None] * shade, coverage[..., None]], axis=2).astype(np.float32)
    hits = rng.binomial(spp, coverage)[..., None] / spp
    noisy = np.concatenate([hits * shade * rng.gamma(2.0, 0.5, (n, n, 1)), hits], axis=2).astype(np.float32)
    return truth, noisy


def test_prefiltered_guides_keep_a_noisy_silhouette_sharp():
    # Measured on real renders (docs/denoise.md): the noisy albedo guide lost detail that
    # the prefiltered albedo + normal guides keep. Here FLIP 0.10 against 0.25 for both.
    truth, noisy = _noisy_disc()
    guided = denoise_rgba(noisy, [1.0] * 3)
    colour_only = denoise_rgba(noisy)
    noisy_guide = noisy.copy()  # the alpha itself as the albedo guide, passed as noisy
    noisy_guide[..., :3] = _oidn({"color": noisy[..., :3], "albedo": albedo_guide(noisy[..., 3:], [1.0] * 3)},
                                 hdr=True)
    assert hdr_flip(guided, truth) < 0.6 * hdr_flip(colour_only, truth)
    assert hdr_flip(guided, truth) < 0.6 * hdr_flip(noisy_guide, truth)
    np.testing.assert_allclose(guided[..., :3].mean(), noisy[..., :3].mean(), rtol=0.03)


@pytest.mark.parametrize("shape, problem", [((1, 8, 4), "too small"), ((8, 1, 4), "too small")])
def test_images_oidn_cannot_filter_are_refused_clearly(shape, problem):
    with pytest.raises(RpnnError, match=problem):
        denoise_rgba(np.ones(shape, np.float32))
    bad = np.ones((4, 4, 4), np.float32)
    bad[1, 2, 0] = np.nan
    with pytest.raises(RpnnError, match="non-finite"):
        denoise_rgba(bad)


def _header(path: Path) -> dict:
    with OpenEXR.File(str(path)) as exr:
        return dict(exr.header())  # the File clears its header when closed


def test_render_records_the_denoiser_in_the_json_line_and_the_exr(tmp_path, capsys):
    scene = scene_copy(MEDIUM, 32, tmp_path)
    common = [str(scene), "--samples", "2", "--progress", "none", "--threads", "2"]
    assert main(["render", *common, "-o", str(tmp_path / "raw.exr")]) == 0
    raw_line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert main(["render", *common, "-o", str(tmp_path / "dn.exr"), "--denoise", "oidn"]) == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert raw_line["denoise"] == {"denoiser": "off"}
    assert line["denoise"]["denoiser"] == "oidn" and line["denoise"]["guide"] == GUIDE
    assert line["denoise"]["pyoidn"].startswith("2.")
    assert json.loads(_header(tmp_path / "dn.exr")["rpnn_denoise"]) == line["denoise"]
    assert json.loads(_header(tmp_path / "raw.exr")["rpnn_denoise"]) == {"denoiser": "off"}
    raw, denoised = read_exr(tmp_path / "raw.exr"), read_exr(tmp_path / "dn.exr")
    np.testing.assert_array_equal(denoised[..., 3], raw[..., 3])  # same samples, alpha as rendered
    assert np.abs(denoised[..., :3] - raw[..., :3]).max() > 1e-3


def test_render_refuses_to_denoise_a_one_pixel_wide_image(tmp_path, capsys):
    scene = scene_copy(MEDIUM, 1, tmp_path)
    code = main(["render", str(scene), "-o", str(tmp_path / "x.exr"), "--samples", "1", "--progress", "none",
                 "--denoise", "oidn"])
    assert code == 2 and "too small to denoise" in capsys.readouterr().err
    assert not (tmp_path / "x.exr").exists()


def test_the_denoise_measurement_scores_every_guide_against_the_reference(tmp_path, capsys):
    scene = scene_copy(MEDIUM, 24, tmp_path)
    for name, samples in (("ref", 64), ("noisy", 2)):
        assert main(["render", str(scene), "-o", str(tmp_path / f"{name}.exr"), "--method", "path_trace",
                     "--samples", str(samples), "--seed", str(samples), "--progress", "none", "--threads", "2"]) == 0
    script = Path(__file__).parents[2] / "samples" / "measure_denoise.py"
    proc = subprocess.run([sys.executable, str(script), str(scene), str(tmp_path / "ref.exr"),
                           str(tmp_path / "noisy.exr")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    rows = {line[16:63].strip(): [float(v) for v in line[63:].split(" / ")] for line in proc.stdout.splitlines()}
    assert len(rows) == 6 and "prefiltered albedo + normal, clean (shipped)" in rows
    assert rows["raw"][0] > 2 * rows["prefiltered albedo + normal, clean (shipped)"][0]  # denoising lowers relMSE
