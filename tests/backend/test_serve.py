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


def _serve_in_process(monkeypatch, capsys, lines: list[str], render) -> list[dict]:
    import io

    from rpnn.cli import _parser
    from rpnn.serve import serve

    monkeypatch.setattr(sys, "stdin", io.StringIO("".join(line + "\n" for line in lines)))
    serve(_parser(), render)
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


def test_only_a_request_that_is_not_json_is_called_not_json(tmp_path, monkeypatch, capsys):
    def render(args):
        raise ValueError("a bug inside the render")

    # A ValueError from the render is a bug, not a bad request: it ends serve with its traceback (the
    # add-on reports "the backend failed unexpectedly (ValueError: ...)"), as it ends `rpnn render`.
    with pytest.raises(ValueError, match="a bug inside the render"):
        _serve_in_process(monkeypatch, capsys, ["[1, 2", json.dumps(["scene.json", "-o", "out.exr"])], render)
    replies = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(replies) == 1 and replies[0]["error"].startswith("a serve request is not JSON (")


def test_serve_answers_a_full_disk_with_the_clis_message(tmp_path, monkeypatch, capsys):
    import errno
    import os

    from rpnn.atomic import WRITE_FIX, full_disk_message

    def render(args):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "numba-cache"))

    replies = _serve_in_process(monkeypatch, capsys, [json.dumps(["scene.json", "-o", "out.exr"])], render)
    assert len(replies) == 1
    disk = replies[0]["error"]
    assert disk == full_disk_message(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "numba-cache")))
    assert "numba-cache" in disk and WRITE_FIX in disk and "no output written" in disk
    assert full_disk_message(OSError(errno.EACCES, "Permission denied")) is None  # not a full disk: raised
