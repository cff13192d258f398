"""`rpnn serve`: one process renders request after request, as `rpnn render` would."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rpnn.image_io import read_exr
from scenes import box_matrix, scene_dict, write_grid, write_scene

pytestmark = pytest.mark.process
RPNN = Path(sys.executable).with_name("rpnn")


def test_serve_answers_each_request_and_renders_as_rpnn_render(tmp_path):
    vdb = write_grid(tmp_path, np.ones((8, 8, 8), np.float32))
    scene = write_scene(tmp_path, scene_dict(str(vdb), box_matrix(1.0, 8), density=2.0, sky=(1.0, 1.0, 1.0),
                                             samples=2))
    requests = [[str(scene), "-o", str(tmp_path / "a.exr"), "--seed", "1"],
                [str(tmp_path / "missing.json"), "-o", str(tmp_path / "b.exr")],
                "not a list",
                [str(scene), "-o", str(tmp_path / "c.exr"), "--seed", "2"]]
    proc = subprocess.run([str(RPNN), "serve"], input="".join(json.dumps(r) + "\n" for r in requests),
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    replies = [json.loads(line) for line in proc.stdout.splitlines()]
    assert len(replies) == 4
    assert replies[0]["output"] == str(tmp_path / "a.exr") and replies[3]["output"] == str(tmp_path / "c.exr")
    assert "does not exist" in replies[1]["error"] and "fix:" in replies[1]["error"]
    assert "send one JSON list" in replies[2]["error"]
    assert not (tmp_path / "b.exr").exists()
    single = subprocess.run([str(RPNN), "render", str(scene), "-o", str(tmp_path / "single.exr"), "--seed", "2"],
                            capture_output=True, text=True, timeout=300)
    assert single.returncode == 0, single.stderr
    np.testing.assert_array_equal(read_exr(tmp_path / "c.exr"), read_exr(tmp_path / "single.exr"))
    assert np.abs(read_exr(tmp_path / "a.exr") - read_exr(tmp_path / "c.exr")).max() > 0  # the seeds reached it
