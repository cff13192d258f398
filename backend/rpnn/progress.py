"""Progress on stderr: a tqdm bar for people, JSON lines for the Blender add-on."""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager
from typing import Callable, Iterator


@contextmanager
def progress_reporter(style: str, label: str, total: int, unit: str) -> Iterator[Callable[[int, int], None]]:
    """A callback progress(done, total) for the chosen style ('bar', 'lines', 'none')."""
    if style == "bar":
        from tqdm import tqdm

        with tqdm(total=total, desc=label, unit=unit, file=sys.stderr, dynamic_ncols=True) as bar:
            def update(done: int, _total: int) -> None:
                bar.update(done - bar.n)
            yield update
    elif style == "lines":
        def report(done: int, total_: int) -> None:
            print(json.dumps({"progress": done / total_, "done": done, "total": total_, "stage": label}),
                  file=sys.stderr, flush=True)
        yield report
    else:
        yield lambda done, total_: None
