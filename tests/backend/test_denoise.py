"""The OpenImageDenoise post-process (rpnn.denoise) and `rpnn render --denoise`."""

import json
from pathlib import Path

import numpy as np
import OpenEXR
import pytest

from rpnn.bench.common import scene_copy
from rpnn.cli import main
from rpnn.denoise import albedo_guide, denoise_rgba
from rpnn.errors import RpnnError
from rpnn.image_io import read_exr

MEDIUM = Path(__file__).parents[2] / "samples" / "bench" / "medium.json"


def test_denoises_a_small_image_and_keeps_alpha():
    rng = np.random.default_rng(0)
    rgba = rng.uniform(0.0, 2.0, (12, 20, 4)).astype(np.float32)
    out = denoise_rgba(rgba, albedo_guide(rgba, [0.9, 0.8, 0.7]))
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
    out = denoise_rgba(rgba, albedo_guide(rgba, [0.99] * 3) if guided else None)
    means = out[..., :3].reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(means, rgba[..., :3].reshape(-1, 3).mean(axis=0), rtol=0.01)
    np.testing.assert_allclose(means, level, rtol=0.01)
    assert np.all(out[..., :3].reshape(-1, 3).std(axis=0) < rgba[..., :3].reshape(-1, 3).std(axis=0) / 4)


def test_albedo_guide_is_coverage_times_albedo():
    rgba = np.zeros((2, 3, 4), np.float32)
    rgba[..., 3] = [[0.0, 0.5, 1.0], [1.2, 0.25, 0.0]]
    guide = albedo_guide(rgba, [1.0, 0.5, 0.2])
    np.testing.assert_allclose(guide[0, 1], [0.5, 0.25, 0.1])
    np.testing.assert_allclose(guide[1, 0], [1.0, 0.5, 0.2])  # coverage clipped to 1
    assert guide.shape == (2, 3, 3) and not guide[0, 0].any()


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
    assert line["denoise"]["denoiser"] == "oidn" and line["denoise"]["guide"] == "albedo"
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
