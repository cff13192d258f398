"""Faults while writing: a full disk, the file size limit and SIGKILL leave every
earlier output as it was.

Disk full is simulated two ways, neither a real full filesystem (that needs a mount):
RLIMIT_FSIZE in a subprocess (the kernel's EFBIG, and SIGXFSZ, which kills by default),
and ENOSPC raised in-process from inside the PNG write.
"""

import errno
import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from rpnn.cli import main
from rpnn.image_io import read_exr
from scenes import box_matrix, scene_dict, write_grid, write_scene

GOOD_EXR = b"previous good render"
GOOD_PNG = b"previous good preview"


@pytest.fixture
def scene(tmp_path):
    rng = np.random.default_rng(3)
    vdb = write_grid(tmp_path, rng.random((8, 8, 8), dtype=np.float32))
    data = scene_dict(str(vdb), box_matrix(1.0, 8), samples=1, sky=(0.5, 0.6, 0.7),
                      suns=[{"direction": [0, 0, -1], "irradiance": [2, 2, 2]}])
    data["camera"]["resolution"] = [96, 96]  # noisy: its EXR is larger than the limit below
    return write_scene(tmp_path, data)


def _outputs(tmp_path):
    out, preview = tmp_path / "out.exr", tmp_path / "out.png"
    out.write_bytes(GOOD_EXR)
    preview.write_bytes(GOOD_PNG)
    return out, preview


def _intact(tmp_path, out, preview):
    assert out.read_bytes() == GOOD_EXR and preview.read_bytes() == GOOD_PNG
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def _backend(script: str, *args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", script, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, **kwargs)


@pytest.mark.faults
def test_file_size_limit_during_the_write_keeps_earlier_outputs(tmp_path, scene):
    out, preview = _outputs(tmp_path)
    script = """
import resource, sys
from rpnn.cli import main
resource.setrlimit(resource.RLIMIT_FSIZE, (8192, 8192))
sys.exit(main(sys.argv[1:]))
"""
    proc = _backend(script, "render", str(scene), "-o", str(out), "--preview", str(preview), "--progress", "none")
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 2, err  # not killed by SIGXFSZ
    assert "File too large" in err and "ulimit -f" in err and "Traceback" not in err, err
    _intact(tmp_path, out, preview)


def test_disk_full_in_the_last_write_keeps_every_earlier_output(tmp_path, scene, capsys, monkeypatch):
    import rpnn.image_io

    def full_disk(path, rgb8, atomic=True):
        with open(path, "wb") as f:
            f.write(b"\x89PNG partial")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(rpnn.image_io, "write_png", full_disk)
    out, preview = _outputs(tmp_path)
    status = main(["render", str(scene), "-o", str(out), "--preview", str(preview), "--progress", "none"])
    err = capsys.readouterr().err
    assert status == 2 and "No space left on device" in err and "free disk space" in err, err
    _intact(tmp_path, out, preview)  # the EXR was complete, yet -o is not replaced without its preview


KILLED_IN_THE_PNG_WRITE = """
import os, signal, sys
import rpnn.image_io
from rpnn.cli import main

def killed(path, rgb8, atomic=True):
    with open(path, "wb") as f:
        f.write(b"\\x89PNG partial")
        f.flush()
    os.kill(os.getpid(), signal.SIGKILL)

rpnn.image_io.write_png = killed
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.faults
def test_sigkill_during_the_write_keeps_earlier_outputs(tmp_path, scene):
    out, preview = _outputs(tmp_path)
    proc = _backend(KILLED_IN_THE_PNG_WRITE, "render", str(scene), "-o", str(out), "--preview", str(preview),
                    "--progress", "none")
    proc.communicate(timeout=600)
    assert proc.returncode == -signal.SIGKILL
    assert out.read_bytes() == GOOD_EXR and preview.read_bytes() == GOOD_PNG
    # a killed process cannot clean up: its temporaries stay beside the outputs, named as such
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")) == [
        f".out.exr.{proc.pid}.tmp", f".out.png.{proc.pid}.tmp"]


@pytest.mark.faults
def test_sigkill_at_random_times_leaves_the_old_or_the_new_output(tmp_path, scene):
    out, preview = _outputs(tmp_path)
    randomness = random.Random(7)
    for _ in range(3):
        proc = _backend("import sys; from rpnn.cli import main; sys.exit(main(sys.argv[1:]))", "render", str(scene),
                        "-o", str(out), "--preview", str(preview), "--progress", "none")
        time.sleep(randomness.uniform(1.0, 8.0))
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=600)
        for path, good in ((out, GOOD_EXR), (preview, GOOD_PNG)):
            content = path.read_bytes()
            assert content == good or (path == out and np.isfinite(read_exr(out)).all()) or \
                content.startswith(b"\x89PNG") and content.endswith(b"IEND\xaeB`\x82")


def test_a_cancel_just_after_the_temporary_is_created_leaves_no_temporary(tmp_path, monkeypatch):
    """SIGTERM (KeyboardInterrupt) can land right after a temporary is created and before
    it is recorded for cleanup: the add-on's cancel test once found one left behind."""
    from pathlib import Path

    from rpnn.atomic import atomic_outputs

    touch = Path.touch

    def touch_then_cancel(self, *args, **kwargs):
        touch(self, *args, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(Path, "touch", touch_then_cancel)
    with pytest.raises(KeyboardInterrupt):
        with atomic_outputs([tmp_path / "out.exr"]):
            pass
    assert list(tmp_path.iterdir()) == []
