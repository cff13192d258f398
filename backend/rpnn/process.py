"""Process set-up, done by the commands (rpnn.cli.main, the test suite), never on import:
the numba kernel cache, thread counts, and the settings the RPNN renderer's speed depends
on (measured in docs/rpnn.md, "Process settings").

An RPNN sample alternates numba kernels (tracing, descriptor) and torch's (network,
novelty score) on the same cores, with tens of MB of arrays per query chunk. Two
defaults of the process cost it time there:

- torch's OpenMP workers keep spinning after each parallel region, on the cores the
  next numba kernel needs. OMP_WAIT_POLICY=PASSIVE lets them sleep. It must be set
  before torch is first imported (OpenMP reads it once), and only for rendering:
  training, one small torch op after another, is faster with spinning workers.
- glibc malloc maps every block above its mmap threshold (128 KiB, adapting up to
  32 MiB) freshly from the kernel and faults it in page by page, on every allocation:
  a descriptor chunk (up to 44 MB) was. A higher threshold keeps such blocks in the
  heap, reused from chunk to chunk; the trim threshold keeps freed heap for the next
  chunk instead of returning it at once.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import hashlib
import os
import shutil
import sys
from pathlib import Path

_CACHE_PREFIX = "numba-"
PACKAGE = Path(__file__).resolve().parent

MMAP_THRESHOLD = 256 << 20  # bytes: above every array of one query chunk
TRIM_THRESHOLD = 512 << 20  # bytes of freed heap kept for reuse
_M_TRIM_THRESHOLD = -1  # mallopt parameters, <malloc.h>
_M_MMAP_THRESHOLD = -3


def tune_for_rendering() -> None:
    """Apply both settings where they can still take effect (the wait policy only
    before torch is imported; malloc's thresholds only with glibc). An
    OMP_WAIT_POLICY the user set is left alone."""
    if "torch" not in sys.modules and "OMP_WAIT_POLICY" not in os.environ:
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
    libc_name = ctypes.util.find_library("c") if sys.platform.startswith("linux") else None
    libc = ctypes.CDLL(libc_name) if libc_name else None
    if libc is not None and hasattr(libc, "mallopt"):
        libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)
        libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD)


def set_threads(threads: int | None) -> None:
    """Use `threads` CPU threads in numba's and torch's parallel regions (None: all cores)."""
    if threads:
        import numba
        import torch

        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        torch.set_num_threads(threads)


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


def use_kernel_cache_of_these_sources() -> Path | None:
    """Point numba at kernel_cache_dir(PACKAGE) and remove the folders of earlier sources;
    returns the folder numba uses (None: numba's default). Call it before any module that
    defines kernels is imported (numba picks a kernel's cache folder when it is defined).
    A NUMBA_CACHE_DIR set by the user is kept; a package folder that cannot be written
    (a read-only install) leaves numba's default."""
    if "NUMBA_CACHE_DIR" in os.environ:
        return Path(os.environ["NUMBA_CACHE_DIR"])
    folder = kernel_cache_dir(PACKAGE)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    os.environ["NUMBA_CACHE_DIR"] = str(folder)
    if "numba" in sys.modules:  # imported first: it has read its settings already
        sys.modules["numba"].core.config.CACHE_DIR = str(folder)
    for old in folder.parent.glob(_CACHE_PREFIX + "*"):
        if old != folder:
            shutil.rmtree(old, ignore_errors=True)
    return folder
