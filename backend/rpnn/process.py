"""Process settings the RPNN renderer's speed depends on (measured in docs/rpnn.md,
"Process settings").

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
import os
import sys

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
