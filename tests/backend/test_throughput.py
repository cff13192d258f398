"""Process settings for rendering (rpnn.process), each checked in a fresh process."""

import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.process

# Page faults per allocate-touch-free cycle of a 44 MB array (one descriptor chunk).
FAULTS = """
import resource, sys
import numpy as np
if sys.argv[1] == "tuned":
    from rpnn.process import tune_for_rendering
    tune_for_rendering()
def cycle():
    block = np.empty(44 << 20, np.uint8)
    block[:] = 1
cycle()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(4):
    cycle()
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 4)
"""

# The environment OpenMP sees when a command has imported torch.
COMMAND = """
import os, sys
from rpnn.cli import main
code = main(sys.argv[1:])
print(code, os.environ.get("OMP_WAIT_POLICY"), "torch" in sys.modules)
"""


def _run(script: str, *args: str, env: dict | None = None) -> str:
    # An in-process render earlier in the test session may have set the policy in ours.
    env = env or {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    out = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr
    return out.stdout.split("\n")[-2]


def test_tuned_process_reuses_large_blocks_instead_of_faulting_them_in():
    assert float(_run(FAULTS, "default")) > 50  # the default maps each block afresh
    assert float(_run(FAULTS, "tuned")) < 5


def test_render_command_lets_openmp_sleep_before_torch_loads(tmp_path):
    code, policy, torch_loaded = _run(COMMAND, "render", str(tmp_path / "missing.json"), "-o",
                                      str(tmp_path / "x.exr")).split()
    assert code == "2" and policy == "PASSIVE" and torch_loaded == "True"


def test_training_keeps_spinning_openmp_workers(tmp_path):
    code, policy, _ = _run(COMMAND, "train", str(tmp_path / "missing"), str(tmp_path / "missing"),
                           str(tmp_path / "model")).split()
    assert code == "2" and policy == "None"


def test_a_policy_the_user_set_is_kept(tmp_path):
    env = dict(os.environ, OMP_WAIT_POLICY="ACTIVE")
    _, policy, _ = _run(COMMAND, "render", str(tmp_path / "missing.json"), "-o", str(tmp_path / "x.exr"),
                        env=env).split()
    assert policy == "ACTIVE"
