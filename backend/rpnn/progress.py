"""Progress on stderr: a tqdm bar for people, JSON lines for the Blender add-on, and
an estimate of the time left."""

from __future__ import annotations

import functools
import json
import sys
import time
from contextlib import contextmanager
from typing import Callable, Iterator

# Work estimated to take longer than this is announced with a line on stderr.
ANNOUNCE_ABOVE_SECONDS = 120.0
# The estimate is made from the progress reported over this long after the first report
# (the first one includes start-up: loading kernels, the RPNN's pilot).
ESTIMATE_AFTER_SECONDS = 2.0
LINE_SECONDS = 0.25  # JSON progress lines at most this often (progress comes per chunk of pixels)


class TimeEstimate:
    """The time left, extrapolated from the rate of progress since the first report."""

    def __init__(self) -> None:
        self._first: tuple[float, float] | None = None
        self.total_seconds: float | None = None  # set once, ESTIMATE_AFTER_SECONDS after the first report
        self.remaining_seconds: float | None = None

    def update(self, done: float, total: int) -> bool:
        """Record progress; True when this report made the first estimate."""
        now = time.perf_counter()
        if self._first is None:
            self._first = (now, done)
            return False
        first_time, first_done = self._first
        if done <= first_done or now - first_time < ESTIMATE_AFTER_SECONDS:
            return False
        rate = (done - first_done) / (now - first_time)
        self.remaining_seconds = max(total - done, 0.0) / rate
        if self.total_seconds is None:
            self.total_seconds = now - first_time + (first_done + total - done) / rate
            return True
        return False


def format_seconds(seconds: float) -> str:
    minutes = round(seconds / 60.0)
    if minutes < 60:
        return f"{max(minutes, 1)} min"
    return f"{minutes // 60} h {minutes % 60:02d} min"


@contextmanager
def progress_reporter(style: str, label: str, total: int, unit: str) -> Iterator[Callable[[float, int], None]]:
    """A callback progress(done, total) for the chosen style ('bar', 'lines', 'none').
    Work estimated to take over ANNOUNCE_ABOVE_SECONDS is announced on stderr ('bar',
    'lines'); JSON lines carry the estimate ('remaining_seconds') once there is one."""
    estimate = TimeEstimate()

    def announce(done: float, total_: int, write: Callable[..., None]) -> None:
        if estimate.update(done, total_) and estimate.total_seconds > ANNOUNCE_ABOVE_SECONDS:
            write(f"rpnn: {label}: estimated time {format_seconds(estimate.total_seconds)} "
                  f"({format_seconds(estimate.remaining_seconds)} left)", file=sys.stderr)

    if style == "bar":
        from tqdm import tqdm

        with tqdm(total=total, desc=label, unit=unit, file=sys.stderr, dynamic_ncols=True,
                  bar_format="{l_bar}{bar}| {n:.1f}/{total_fmt} [{elapsed}<{remaining}, {rate_fmt}]") as bar:
            def update(done: float, total_: int) -> None:
                bar.update(done - bar.n)
                announce(done, total_, tqdm.write)  # above the bar
            yield update
    elif style == "lines":
        last_line = -LINE_SECONDS

        def report(done: float, total_: int) -> None:
            nonlocal last_line
            announce(done, total_, functools.partial(print, flush=True))
            now = time.perf_counter()
            if now - last_line < LINE_SECONDS and done < total_:
                return
            last_line = now
            line = {"progress": done / total_, "done": done, "total": total_, "stage": label}
            if estimate.remaining_seconds is not None:
                line["remaining_seconds"] = round(estimate.remaining_seconds, 1)
            print(json.dumps(line), file=sys.stderr, flush=True)
        yield report
    else:
        yield lambda done, total_: None
