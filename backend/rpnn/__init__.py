"""RPNN backend: scene file -> volumes, lights, camera -> path tracing -> EXR.

Pure Python + numpy + numba + torch; never imports bpy.
"""

import hashlib
import os
import shutil
import sys
from pathlib import Path

__version__ = "0.1.0"

_CACHE_PREFIX = "numba-"


def kernel_cache_dir(package: Path) -> Path:
    """Where numba caches the package's compiled kernels: a folder named by a hash of
    every source file under `package`.

    numba's cache=True notices edits to the file that defines a kernel, not to the
    files whose jitted functions it compiles in (density_at into the descriptor and the
    tracer, the phase functions, the RNG; numba PRs 8396 and 9563 to change that were
    not merged). After an edit or an update a cached kernel could run the old code, and
    tests pass against it. With a folder per version of the sources every change
    compiles afresh."""
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return package / "__pycache__" / (_CACHE_PREFIX + digest.hexdigest()[:16])


def _use_kernel_cache_of_these_sources() -> None:
    """Point numba (imported after this, by the modules that define kernels) at
    kernel_cache_dir and drop the folders of earlier sources. A NUMBA_CACHE_DIR set
    by the user is left alone."""
    if "NUMBA_CACHE_DIR" in os.environ:
        return
    folder = kernel_cache_dir(Path(__file__).resolve().parent)
    os.environ["NUMBA_CACHE_DIR"] = str(folder)
    if "numba" in sys.modules:  # imported first: it has read its settings already
        sys.modules["numba"].core.config.CACHE_DIR = str(folder)
    for old in folder.parent.glob(_CACHE_PREFIX + "*"):
        if old != folder:
            shutil.rmtree(old, ignore_errors=True)


_use_kernel_cache_of_these_sources()
