"""The numba kernel cache follows the package's sources (rpnn.kernel_cache_dir)."""

import os
import subprocess
import sys
from pathlib import Path

import rpnn
from rpnn import kernel_cache_dir


def _package(root: Path) -> Path:
    (root / "tracing").mkdir(parents=True)
    (root / "tracing" / "medium.py").write_text("def density_at(values, x):\n    return values[x]\n")
    (root / "descriptor.py").write_text("from .tracing.medium import density_at\n")
    return root


def test_any_source_edit_moves_the_cache_and_none_keeps_it(tmp_path):
    package = _package(tmp_path / "pkg")
    first = kernel_cache_dir(package)
    assert first == kernel_cache_dir(package) and first.parent == package / "__pycache__"
    # An edit to the callee's file, not to the file that defines the kernel: the case
    # numba's own invalidation misses.
    (package / "tracing" / "medium.py").write_text("def density_at(values, x):\n    return 0.0\n")
    assert kernel_cache_dir(package) != first
    (package / "tracing" / "medium.py").write_text("def density_at(values, x):\n    return values[x]\n")
    assert kernel_cache_dir(package) == first
    (package / "tracing" / "new.py").write_text("")
    assert kernel_cache_dir(package) != first


def _cache_dir_in_a_fresh_process(env: dict) -> str:
    code = "import rpnn, numba; print(numba.config.CACHE_DIR)"
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          check=True).stdout.strip()


def test_importing_rpnn_points_numba_at_the_cache_of_these_sources(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    expected = kernel_cache_dir(Path(rpnn.__file__).resolve().parent)
    stale = expected.parent / "numba-0123456789abcdef"  # the kernels of earlier sources
    stale.mkdir(parents=True, exist_ok=True)
    assert _cache_dir_in_a_fresh_process(env) == str(expected)
    assert not stale.exists()
    # A folder the user chose is left alone.
    assert _cache_dir_in_a_fresh_process({**env, "NUMBA_CACHE_DIR": str(tmp_path)}) == str(tmp_path)
