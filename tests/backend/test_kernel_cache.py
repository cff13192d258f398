"""The numba kernel cache follows the package's sources (rpnn.process), set up explicitly:
importing rpnn changes nothing."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rpnn import process
from rpnn.process import PACKAGE, kernel_cache_dir, use_kernel_cache_of_these_sources

pytestmark = pytest.mark.process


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


# What a fresh process sees: NUMBA_CACHE_DIR, numba's setting, where a kernel is cached,
# and how often code of the package hashed anything.
PROBE = """
import hashlib, json, os, sys
package_calls = []
real_sha256 = hashlib.sha256
def counting_sha256(*args):
    if sys._getframe(1).f_code.co_filename.startswith({package!r}):
        package_calls.append(1)
    return real_sha256(*args)
hashlib.sha256 = counting_sha256
{before}
import rpnn.tracing.integrator as kernels
import numba
print(json.dumps([os.environ.get("NUMBA_CACHE_DIR"), numba.config.CACHE_DIR,
                  kernels.sample_collision._cache.cache_path, len(package_calls)]))
"""

SET_UP = "from rpnn.process import use_kernel_cache_of_these_sources\nuse_kernel_cache_of_these_sources()"


def _probe(before: str, env: dict) -> list:
    code = PROBE.format(package=str(PACKAGE), before=before)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.splitlines()[-1])


@pytest.fixture
def stale_folder():
    """A cache folder of earlier sources, in the package's own __pycache__."""
    folder = PACKAGE / "__pycache__" / "numba-0123456789abcdef"
    folder.mkdir(parents=True, exist_ok=True)
    yield folder
    if folder.exists():
        folder.rmdir()


def _env_without_cache_dir() -> dict:
    return {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}


def _cache_folders() -> set:
    return set((PACKAGE / "__pycache__").glob("numba-*"))


def test_importing_rpnn_and_a_kernel_module_touches_nothing(stale_folder):
    folders = _cache_folders()
    variable, numba_setting, kernel_cache, hashes = _probe("import rpnn", _env_without_cache_dir())
    assert variable is None and numba_setting == "" and hashes == 0
    assert not kernel_cache.startswith(str(PACKAGE / "__pycache__" / "numba-"))  # numba's own default
    assert stale_folder.exists() and _cache_folders() == folders


@pytest.mark.parametrize("before", [SET_UP, "import numba\n" + SET_UP], ids=["numba-after", "numba-first"])
def test_the_set_up_points_numba_at_these_sources_folder_and_removes_stale_ones(stale_folder, before):
    expected = str(kernel_cache_dir(PACKAGE))
    variable, numba_setting, kernel_cache, hashes = _probe(before, _env_without_cache_dir())
    assert variable == expected and numba_setting == expected and hashes == 1
    assert Path(kernel_cache).is_relative_to(expected)
    assert not stale_folder.exists()


def test_a_cache_folder_the_user_chose_is_kept(stale_folder, tmp_path):
    variable, numba_setting, kernel_cache, _ = _probe(SET_UP, {**_env_without_cache_dir(),
                                                               "NUMBA_CACHE_DIR": str(tmp_path)})
    assert variable == numba_setting == str(tmp_path) and Path(kernel_cache).is_relative_to(tmp_path)
    assert stale_folder.exists()  # the package's folders are not ours to clean then


def test_the_cli_sets_the_cache_up_before_the_command_imports_its_kernels(tmp_path):
    code = ("import sys, rpnn.cli\n"
            f"code = rpnn.cli.main(['render', {str(tmp_path / 'missing.json')!r}, '-o', {str(tmp_path / 'x.exr')!r}])\n"
            "import rpnn.tracing.integrator as kernels\n"
            "print(code, kernels.sample_collision._cache.cache_path)")
    out = subprocess.run([sys.executable, "-c", code], env=_env_without_cache_dir(), capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    code, kernel_cache = out.stdout.split()
    assert code == "2" and Path(kernel_cache).is_relative_to(kernel_cache_dir(PACKAGE))


def test_a_package_folder_that_cannot_be_written_leaves_numbas_default(tmp_path, monkeypatch):
    package = _package(tmp_path / "pkg")
    (package / "__pycache__").write_text("")  # a file where the folder would go: mkdir fails, as read-only would
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setattr(process, "PACKAGE", package)
    assert use_kernel_cache_of_these_sources() is None
    assert "NUMBA_CACHE_DIR" not in os.environ
