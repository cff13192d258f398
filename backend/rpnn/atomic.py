"""Safe file handling: inputs are checked without opening them (a FIFO would block),
outputs never coincide with inputs, and every output goes to a temporary file beside
its target that is renamed over it only when all of a command's outputs are complete,
so a crash, a cancel or a full disk never leaves a partial file or destroys an earlier
output."""

from __future__ import annotations

import errno
import os
import stat
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Mapping

from .errors import RpnnError

WRITE_FIX = ("free disk space, raise the file size limit (`ulimit -f`) or choose another output folder")
FULL_DISK_ERRNOS = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT)


def full_disk_message(exc: OSError) -> str | None:
    """What to tell the user about a full disk, a file over the size limit or a full quota
    outside the outputs' own writes (e.g. numba saving its kernel cache); None for any
    other OSError."""
    if exc.errno not in FULL_DISK_ERRNOS:
        return None
    return f"{exc.strerror} while writing '{exc.filename or 'a file'}'; no output written\n  fix: {WRITE_FIX}"


def check_input_file(path: Path, what: str, fix: str = "check the path") -> Path:
    """Refuse a missing, unreadable or non-regular input file with a message naming
    `what` it is (e.g. "volumes[0].vdb: VDB file"); only stats it."""
    path = Path(path)
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise RpnnError(f"{what} '{path}' does not exist", fix) from None
    except OSError as exc:
        problem = "is a symlink loop" if exc.errno == errno.ELOOP else f"cannot be opened ({exc.strerror})"
        raise RpnnError(f"{what} '{path}' {problem}", fix) from None
    if stat.S_ISDIR(mode):
        raise RpnnError(f"{what} '{path}' is a folder, not a file", fix)
    if not stat.S_ISREG(mode):
        raise RpnnError(f"{what} '{path}' is not a regular file (a FIFO, socket or device)", fix)
    if not os.access(path, os.R_OK):
        raise RpnnError(f"{what} '{path}' is not readable (permission denied)", fix)
    return path


def _same_file(a: Path, b: Path) -> bool:
    """The same location by resolved path, or the same file by identity (hard links)."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def check_outputs(outputs: Mapping[str, Path | None], inputs: Mapping[str, Path | None]) -> None:
    """Refuse outputs (option name -> path) that coincide with each other or with an
    input (description -> path), that are folders or that sit in a missing folder."""
    named = [(name, Path(path)) for name, path in outputs.items() if path is not None]
    for i, (name, path) in enumerate(named):
        for other_name, other in named[:i]:
            if _same_file(path, other):
                raise RpnnError(f"{other_name} and {name} are the same file '{path}'",
                                f"give {name} a path of its own")
        for what, source in inputs.items():
            if source is not None and _same_file(path, Path(source)):
                raise RpnnError(f"{name} '{path}' is {what}: the output would replace an input",
                                f"choose another path for {name}")
        if path.is_dir():
            raise RpnnError(f"{name} '{path}' is a folder", f"give {name} a file path inside it")
        if path.exists() and not path.is_file():
            raise RpnnError(f"{name} '{path}' exists and is not a regular file", f"choose another path for {name}")
        if not path.parent.is_dir():
            raise RpnnError(f"{name}: output folder '{path.parent}' does not exist", "create it or choose another path")


def _temporary(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


@contextmanager
def atomic_outputs(paths: list[Path]) -> Iterator[list[Path]]:
    """Temporary paths beside each of `paths`, created on entry (so an unwritable folder
    fails before any work) and renamed onto their targets only if the block succeeds;
    on any failure every target keeps its previous content."""
    paths = [Path(p) for p in paths]
    temps: list[Path] = []
    try:
        for path in paths:
            if not path.parent.is_dir():
                raise RpnnError(f"output folder '{path.parent}' does not exist",
                                "create it or choose another output path")
            tmp = _temporary(path)
            temps.append(tmp)  # before it exists: a cancel (SIGTERM) right after touch() still removes it
            try:
                tmp.touch()
            except OSError as exc:
                raise RpnnError(f"cannot write to the output folder '{path.parent}' ({exc.strerror})",
                                "choose a writable output path") from None
        yield temps
        for tmp, path in zip(temps, paths):
            try:
                os.replace(tmp, path)
            except OSError as exc:
                raise RpnnError(f"cannot replace '{path}' ({exc.strerror})", "choose another output path") from exc
    finally:
        for tmp in temps:
            if tmp.exists():
                tmp.unlink()


@contextmanager
def write_errors(paths: list[Path]) -> Iterator[None]:
    """Turn an OSError (disk full, file too large) or an image library's RuntimeError
    while writing `paths` into an RpnnError."""
    try:
        yield
    except (OSError, RuntimeError) as exc:
        detail = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise RpnnError(f"writing {', '.join(map(str, paths))} failed ({detail}); earlier files are kept",
                        WRITE_FIX) from exc


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path beside `path`, renamed onto it if the block (which only writes
    it) succeeds."""
    with atomic_outputs([path]) as (tmp,), write_errors([path]):
        yield tmp
