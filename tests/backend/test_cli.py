"""The `rpnn` console command as installed in the environment."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rpnn.cli import main
from rpnn.image_io import read_exr, write_exr

RPNN = Path(sys.executable).with_name("rpnn")


@pytest.mark.parametrize("args", [[], ["render"], ["compare"], ["datagen"], ["train"], ["bench"], ["bench", "pt"],
                                  ["bench", "rpnn"], ["bench", "chart"], ["bench", "flicker"], ["calibrate"]])
def test_help(args):
    out = subprocess.run([str(RPNN), *args, "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "usage: rpnn" in out.stdout


def test_version():
    out = subprocess.run([str(RPNN), "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.startswith("rpnn ")


def test_render_sample_scene_writes_exr_and_png(tmp_path):
    scene = Path(__file__).parents[2] / "samples" / "scenes" / "cumulus.json"
    out = subprocess.run([str(RPNN), "render", str(scene), "-o", str(tmp_path / "c.exr"), "--preview",
                          str(tmp_path / "c.png"), "--samples", "1", "--progress", "lines"],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    image = read_exr(tmp_path / "c.exr")
    assert image.shape == (192, 256, 4) and np.isfinite(image).all()
    assert 0.05 < image[..., 3].mean() < 0.9  # the cloud covers part of the frame
    assert (tmp_path / "c.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    progress = [json.loads(line) for line in out.stderr.splitlines() if line.startswith("{")]
    assert progress[-1]["progress"] == 1.0


def test_compare_reports_metrics_and_difference(tmp_path, capsys):
    ref = np.full((8, 8, 4), 0.5, np.float32)
    test = ref.copy()
    test[..., :3] *= 1.1
    write_exr(tmp_path / "ref.exr", ref)
    write_exr(tmp_path / "test.exr", test)
    assert main(["compare", str(tmp_path / "test.exr"), str(tmp_path / "ref.exr"), "--json",
                 "--diff", str(tmp_path / "diff.exr")]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["mean_ratio"] == pytest.approx(1.1, rel=1e-5)
    assert metrics["relmse"] == pytest.approx(0.05 ** 2 / (0.25 + 0.01), rel=1e-4)
    assert 0.0 < metrics["flip"] < 0.2
    np.testing.assert_allclose(read_exr(tmp_path / "diff.exr")[..., :3], 0.05, rtol=1e-5)
