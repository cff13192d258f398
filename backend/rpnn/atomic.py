"""Atomic writes: every output goes to a temporary file beside its target and is
renamed over it only when complete, so a crash or a cancel never leaves a partial
file and never destroys a good earlier output."""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from .errors import RpnnError


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path beside `path`, renamed onto it if the block succeeds."""
    path = Path(path)
    if not path.parent.is_dir():
        raise RpnnError(f"output folder '{path.parent}' does not exist", "create it or choose another output path")
    if not os.access(path.parent, os.W_OK):
        raise RpnnError(f"output folder '{path.parent}' is not writable", "choose a writable output path")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
