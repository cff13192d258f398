"""Run the external backend (`rpnn`) as a separate process. No bpy here.

The backend reports progress as JSON lines on stderr (`--progress lines`) and its
errors as `rpnn: error: ...`; a reader thread collects both so Blender's UI thread
only polls.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import threading
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path


class BackendError(Exception):
    """The backend could not be started or failed; the message is for the user."""


def backend_command(preference: str) -> list[str]:
    """The backend command: $RPNN_BACKEND if set, else the add-on preference."""
    text = os.environ.get("RPNN_BACKEND") or preference or "rpnn"
    command = shlex.split(text)
    if not command:
        raise BackendError("no backend command is set: set 'Backend' in the RPNN add-on preferences")
    executable = shutil.which(command[0])
    if executable is None:
        raise BackendError(f"the RPNN backend '{command[0]}' was not found: install the backend (make venv) and set "
                           "'Backend' in the add-on preferences (or RPNN_BACKEND) to its `rpnn` command, "
                           "e.g. /path/to/repo/.venv/bin/rpnn")
    return [executable, *command[1:]]


def backend_version(command: list[str]) -> str:
    try:
        proc = subprocess.run([*command, "--version"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise BackendError(f"the RPNN backend '{command[0]}' could not be run: {exc}") from exc
    if proc.returncode != 0 or not proc.stdout.startswith("rpnn "):
        raise BackendError(f"'{' '.join(command)} --version' failed (exit {proc.returncode}): "
                           f"{(proc.stderr or proc.stdout).strip()[-300:]}")
    return proc.stdout.strip()


@dataclass
class Progress:
    fraction: float = 0.0
    stage: str = ""


class BackendProcess:
    """One running backend command."""

    def __init__(self, command: list[str], requests: bool = False) -> None:
        """`requests`: the process reads requests on its stdin (`rpnn serve`)."""
        self.command = command
        self.progress = Progress()
        self._log: list[str] = []
        try:
            self._proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                          stdin=subprocess.PIPE if requests else subprocess.DEVNULL)
        except OSError as exc:
            raise BackendError(f"could not start the RPNN backend '{command[0]}': {exc}") from exc
        self._stdout: list[str] = []
        self._threads = [threading.Thread(target=self._read_stderr, daemon=True),
                         threading.Thread(target=self._read_stdout, daemon=True)]
        for thread in self._threads:
            thread.start()

    def _read_stderr(self) -> None:
        for line in self._proc.stderr:
            line = line.rstrip("\n")
            if line.startswith("{"):
                try:
                    report = json.loads(line)
                    self.progress = Progress(float(report["progress"]), str(report.get("stage", "")))
                    continue
                except (ValueError, KeyError):
                    pass
            self._log.append(line)

    def _read_stdout(self) -> None:
        for line in self._proc.stdout:
            self._stdout.append(line.rstrip("\n"))

    def poll(self) -> int | None:
        return self._proc.poll()

    def wait(self) -> int:
        code = self._proc.wait()
        for thread in self._threads:
            thread.join(timeout=5)
        return code

    def cancel(self, outputs: Iterable[Path] = ()) -> None:
        """End the process (SIGTERM, SIGKILL after 10 s) and remove what it may have left
        beside `outputs`: the backend's temporaries `.{name}.{pid}.tmp` (rpnn.atomic), which
        it removes itself on SIGTERM but not when killed."""
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        for output in outputs:
            Path(output).with_name(f".{Path(output).name}.{self._proc.pid}.tmp").unlink(missing_ok=True)

    @property
    def stdout(self) -> list[str]:
        return list(self._stdout)

    def error_message(self) -> str:
        """The backend's own error message, or the tail of what it printed."""
        return error_message(self._log, self._proc.returncode)


class BackendServer(BackendProcess):
    """`rpnn serve`: one backend process rendering request after request (frames), so
    Python, torch and the kernel cache load once."""

    def __init__(self, backend: list[str]) -> None:
        super().__init__([*backend, "serve"], requests=True)
        self.backend = backend

    def submit(self, render_arguments: list[str]) -> None:
        """Start a render (the arguments of `rpnn render`); see reply()."""
        self._stdout.clear()
        self._log.clear()
        self.progress = Progress()
        try:
            self._proc.stdin.write(json.dumps(render_arguments) + "\n")
            self._proc.stdin.flush()
        except OSError as exc:
            raise BackendError(f"the RPNN backend stopped taking renders ({exc}): {self.error_message()}") from exc

    def reply(self) -> dict | None:
        """The current render's answer once it has come: its summary, or {"error": message}."""
        for line in self.stdout:
            if line.startswith("{"):
                try:
                    return json.loads(line)
                except ValueError:
                    pass
        return None

    def close(self) -> None:
        """End the process after its current render (stdin closed); killed if it lingers."""
        if self._proc.poll() is None:
            try:
                self._proc.stdin.close()
                self._proc.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                self.cancel()


def error_message(lines: list[str], code: int | None) -> str:
    """What a failed backend run tells the user: its first `rpnn: error:` line with the
    `fix:` line after it; failing that, the last line of a Python traceback, never the
    traceback itself; else the tail of what it printed."""
    errors = [i for i, line in enumerate(lines) if line.startswith("rpnn: error:")]
    if errors:
        first = errors[0]
        message = lines[first][len("rpnn: error:"):].strip()
        if first + 1 < len(lines) and lines[first + 1].strip().startswith("fix:"):
            message += "\n  " + lines[first + 1].strip()
        return message
    how = f"was killed by signal {-code}" if code is not None and code < 0 else f"exited with status {code}"
    if any(line.startswith("Traceback (most recent call last)") for line in lines):
        last = next((line.strip() for line in reversed(lines) if line.strip()), "")
        return f"the backend failed unexpectedly ({last}); run it in a terminal to see the details"
    tail = "\n".join(lines[-8:]).strip()
    return f"the backend {how}" + (f": {tail}" if tail else "")
