"""A running render ends within about a second of SIGINT or SIGTERM, writing nothing."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from scenes import perspective_camera, scene_dict, write_grid, write_scene

RPNN = Path(sys.executable).with_name("rpnn")


def _slow_scene(folder: Path) -> Path:
    """A dense, white sphere (the shipped models' phase function) at a resolution and
    sample count that would take hours."""
    n = 32
    g = np.indices((n, n, n)).astype(np.float32) - (n - 1) / 2
    values = (np.sqrt((g ** 2).sum(0)) < n / 2 - 1).astype(np.float32)
    vdb = write_grid(folder, values)
    scene = scene_dict(str(vdb), [[2 / n, 0, 0, -1 + 1 / n], [0, 2 / n, 0, -1 + 1 / n], [0, 0, 2 / n, -1 + 1 / n],
                                  [0, 0, 0, 1]], density=40.0, albedo=(0.999, 0.999, 0.999),
                       phase={"type": "henyey_greenstein", "g": 0.857},
                       suns=[{"direction": [0.3, 0.5, -0.8], "irradiance": [3.0] * 3}], sky=(0.1, 0.1, 0.1),
                       camera=perspective_camera((0.0, -4.0, 0.0), resolution=(1024, 1024)), samples=100000,
                       max_bounces=4096)
    return write_scene(folder, scene)


@pytest.mark.faults
@pytest.mark.parametrize("signum, method", [(signal.SIGTERM, "path_trace"), (signal.SIGINT, "path_trace"),
                                            (signal.SIGTERM, "rpnn")])
def test_signal_ends_a_running_render_quickly_and_keeps_the_old_output(tmp_path, signum, method):
    scene = _slow_scene(tmp_path)
    output = tmp_path / "out.exr"
    output.write_bytes(b"the previous render")
    args = [str(RPNN), "render", str(scene), "-o", str(output), "--method", method, "--progress", "lines"]
    if method == "rpnn":
        args += ["--explicit-bounces", "1"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 600  # kernels compile on the first run after an edit
        for line in proc.stderr:  # wait until the sample passes have started
            if line.startswith("{") and json.loads(line)["progress"] > 0.0 or time.monotonic() > deadline:
                break
        assert proc.poll() is None, f"the render ended before the signal: {proc.communicate()[1]}"
        sent = time.monotonic()
        proc.send_signal(signum)
        _, stderr = proc.communicate(timeout=30)
        seconds = time.monotonic() - sent
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 130, stderr
    assert "cancelled" in stderr
    assert seconds < 1.0, f"the render took {seconds:.1f} s to end after the signal"
    assert output.read_bytes() == b"the previous render"
    assert not any(p.name != output.name and p.suffix in (".exr", ".tmp") for p in tmp_path.iterdir())
