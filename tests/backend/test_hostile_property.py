"""Property: a valid scene file mutated at one field (wrong type, non-finite, extreme,
removed) renders to a finite image with exit 0, or fails with exit 2 and a message;
never a traceback, never a NaN image, never longer than a time bound. Each example
runs rpnn.cli.main in a forked child of the test process (compiled kernels inherited,
about 0.1 s at 4x4 pixels and one sample), so a kernel that never returns is killed at
the bound instead of hanging the test.

RPNN_PROPERTY_EXAMPLES sets the number of examples (default 300)."""

import json
import math
import os
import signal
import sys
import time
import traceback
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings, strategies as st

from rpnn.cli import main
from rpnn.image_io import read_exr
from scenes import box_matrix, scene_dict, write_grid

SECONDS_PER_EXAMPLE = 20
GOOD = b"previous good render"

EXTREME_NUMBERS = [math.nan, math.inf, -math.inf, 1e308, -1e308, 3e38, 1e30, 1e-308, 5e-324, 0, 0.0, -0.0, -1, 1,
                   0.5, 2, 2**31, 2**63, 2**64, -(2**70), 10**400, True, False]
WRONG_TYPES = [None, "", "1", "nan", [], {}, [1], [[1, 2], [3]], {"a": 1}, [math.nan] * 3, [1e308] * 3,
               [0, 0, 0], [-1, -1, -1], [1e30] * 4, [2**64] * 2, "\udcff", "x" * 10000, [[0] * 4] * 4,
               [[math.nan] * 4] * 4]
REMOVE = object()


def _scene(vdb: Path) -> dict:
    scene = scene_dict(str(vdb), box_matrix(1.0, 4), samples=1, max_bounces=8,
                       suns=[{"direction": [0.3, 0.2, -1.0], "irradiance": [3.0, 3.0, 3.0], "angle": 0.01}],
                       sky=(0.1, 0.2, 0.3))
    scene["camera"]["resolution"] = [4, 4]
    return scene


def _base(folder: Path) -> dict:
    return _scene(write_grid(folder, np.linspace(0.0, 2.0, 64, dtype=np.float32).reshape(4, 4, 4)))


def _paths(node, prefix=()):
    """Every field of the scene: dict keys and list items, containers included."""
    yield prefix
    children = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, child in children:
        yield from _paths(child, prefix + (key,))


FIELDS = [path for path in _paths(_scene(Path("grid.vdb"))) if path]


def _mutated(scene: dict, path: tuple, value) -> dict:
    scene = json.loads(json.dumps(scene))
    target = scene
    for key in path[:-1]:
        target = target[key]
    if value is REMOVE:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return scene


def _run_forked(argv: list[str], log: Path, seconds: float) -> tuple[int | None, bool]:
    """main(argv) in a forked child with stdout and stderr to `log`: (its exit status,
    1 for an uncaught exception with its traceback in the log; whether it outlived
    `seconds` and was sent SIGINT, Ctrl-C). The status is None if SIGINT did not end
    it within 10 s either (then it is killed)."""
    pid = os.fork()
    if pid == 0:  # the child: never returns into pytest
        code = 1
        try:
            signal.signal(signal.SIGINT, signal.default_int_handler)
            descriptor = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
            os.dup2(descriptor, 1)
            os.dup2(descriptor, 2)
            sys.stdout = sys.stderr = open(descriptor, "w", closefd=False)
            code = main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        except BaseException:
            traceback.print_exc()
        finally:
            sys.stderr.flush()
            os._exit(code)
    interrupted = False
    for bound, then in ((seconds, signal.SIGINT), (10.0, signal.SIGKILL)):
        deadline = time.monotonic() + bound
        while time.monotonic() < deadline:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                return os.waitstatus_to_exitcode(status), interrupted
            time.sleep(0.01)
        os.kill(pid, then)
        interrupted = True
    os.waitpid(pid, 0)
    return None, True


@pytest.fixture(scope="module")
def compiled(tmp_path_factory):
    """One render outside the time bound: the kernels compile on the first call after an edit."""
    folder = tmp_path_factory.mktemp("compile")
    scene_path = folder / "scene.json"
    scene_path.write_text(json.dumps(_base(folder)))
    assert main(["render", str(scene_path), "-o", str(folder / "out.exr"), "--progress", "none"]) == 0


def _number_at_least(value, bound: float) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and value >= bound


def _long_work(field: tuple, value) -> bool:
    """Valid input that takes long at any speed: many samples or pixels. It must show
    progress and end on Ctrl-C (exit 130), not finish within the bound."""
    return (field[-2:] == ("render", "samples") and _number_at_least(value, 10**5)) or \
        (len(field) == 3 and field[:2] == ("camera", "resolution") and _number_at_least(value, 10**5))


values = st.one_of(st.sampled_from(EXTREME_NUMBERS), st.sampled_from(WRONG_TYPES), st.just(REMOVE),
                   st.floats(allow_nan=True, allow_infinity=True), st.integers(min_value=-(2**80), max_value=2**80),
                   st.text(max_size=8))


# No shrinking: an example is already one field and one value, and shrinking a hang
# would cost the time bound per step.
@pytest.mark.faults
@settings(max_examples=int(os.environ.get("RPNN_PROPERTY_EXAMPLES", "300")), deadline=None, derandomize=True,
          phases=(Phase.explicit, Phase.reuse, Phase.generate),
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(field=st.sampled_from(FIELDS), value=values)
def test_a_mutated_scene_renders_finite_or_fails_clearly(compiled, tmp_path_factory, field, value):
    folder = tmp_path_factory.mktemp("mutant")
    scene = _mutated(_base(folder), field, value)
    if value is not REMOVE and field[-1] == "vdb" and isinstance(value, str) and value:
        value = str(folder / "not-there.vdb")  # never a path outside the test folder
        scene = _mutated(scene, field, value)
    scene_path = folder / "scene.json"
    scene_path.write_text(json.dumps(scene))  # NaN and Infinity as JSON's common extension
    out = folder / "out.exr"
    out.write_bytes(GOOD)
    where = ".".join(map(str, field))
    log = folder / "log.txt"
    status, interrupted = _run_forked(["render", str(scene_path), "-o", str(out), "--progress", "none",
                                       "--threads", "1"], log, SECONDS_PER_EXAMPLE)
    err = log.read_text(errors="replace")
    assert status is not None, f"{where} = {value!r}: a hang: still running 10 s after Ctrl-C"
    if interrupted:
        assert _long_work(field, value), f"{where} = {value!r}: still rendering after {SECONDS_PER_EXAMPLE} s"
        assert status == 130 and out.read_bytes() == GOOD, f"{where} = {value!r}: Ctrl-C gave exit {status}\n{err}"
        return
    assert "Traceback" not in err, f"{where} = {value!r}:\n{err}"
    assert status in (0, 2), f"{where} = {value!r}: exit {status}\n{err}"
    if status == 0:
        image = read_exr(out)
        assert np.isfinite(image).all(), f"{where} = {value!r}: exit 0 with a non-finite image"
    else:
        assert "rpnn: error:" in err, f"{where} = {value!r}: exit 2 without a message\n{err}"
        assert out.read_bytes() == GOOD
