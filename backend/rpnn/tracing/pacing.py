"""Parallel kernels run in chunks that each take a fraction of a second.

numba kernels hold the GIL, so Python signal handlers (Ctrl-C, SIGTERM) run only
between kernel calls, and progress can only be reported between them. A kernel over
n items (pixels, points) is therefore called on consecutive ranges [k0, k1) of its
iteration order; the chunk size adapts to the measured time per item. Every item
keeps its own random stream, so the results do not depend on the chunking.
"""

from __future__ import annotations

import time
from typing import Callable

import numba

# Seconds one chunk should take: signals are handled and progress reported this often.
CHUNK_SECONDS = 0.1
# A chunk grows at most this factor over the last one (its first call may include
# loading the compiled kernel, which makes the measured rate too slow, never too fast).
_GROWTH = 4


class Pacer:
    """Runs kernels in chunks of about `target_seconds`; `on_chunk(work)` is called after
    each chunk with the work it did (items x work per item). It remembers each kernel's
    measured seconds per unit of work, so one pacer serves a render's repeated calls."""

    def __init__(self, on_chunk: Callable[[float], None] | None = None,
                 target_seconds: float = CHUNK_SECONDS) -> None:
        self.on_chunk = on_chunk
        self.target_seconds = target_seconds
        self._seconds_per_work: dict[object, float] = {}

    def run(self, kernel: Callable, n: int, work_per_item: float, *args) -> None:
        """kernel(*args, k0, k1) for consecutive ranges covering [0, n)."""
        work_per_item = max(float(work_per_item), 1e-9)
        rate = self._seconds_per_work.get(kernel)
        size = 16 * numba.get_num_threads()
        k = 0
        while k < n:
            if rate is not None:
                size = min(_GROWTH * size, max(1, int(self.target_seconds / (rate * work_per_item))))
            end = min(n, k + size)
            started = time.perf_counter()
            kernel(*args, k, end)
            rate = max(time.perf_counter() - started, 1e-9) / ((end - k) * work_per_item)
            self._seconds_per_work[kernel] = rate
            if self.on_chunk is not None:
                self.on_chunk((end - k) * work_per_item)
            k = end
