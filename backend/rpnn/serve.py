"""`rpnn serve`: renders one after another in one process (the Blender engine's frames).

Each stdin line is a JSON list of `rpnn render` arguments; after each render one JSON
line on stdout: the render's own summary, or {"error": ...}. Python, torch and the
kernel cache are loaded once. stdin closed: exit 0; SIGTERM / Ctrl-C: exit 130 with the
current render's output unwritten, as `rpnn render`. An unexpected exception (a bug)
ends serve with its traceback, as it ends `rpnn render`.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Callable

from .atomic import full_disk_message
from .errors import RpnnError


def _reply(values: dict) -> None:
    print(json.dumps(values), flush=True)


def serve(parser: argparse.ArgumentParser, render: Callable[[argparse.Namespace], None]) -> None:
    for line in sys.stdin:
        if not line.strip():
            continue
        try:
            try:
                argv = json.loads(line)
            except json.JSONDecodeError as exc:
                raise RpnnError(f"a serve request is not JSON ({exc})",
                                "send one JSON list of `rpnn render` arguments per line") from None
            if not isinstance(argv, list) or not all(isinstance(a, str) for a in argv):
                raise RpnnError(f"a serve request is {line.strip()[:80]!r}",
                                "send one JSON list of `rpnn render` arguments per line")
            try:
                args = parser.parse_args(["render", *argv])
            except SystemExit:  # argparse printed the reason on stderr
                raise RpnnError("the render arguments were refused (see the message above)",
                                "send the arguments `rpnn render` accepts") from None
            render(args)
            sys.stdout.flush()
        except RpnnError as exc:
            _reply({"error": str(exc)})
        except OSError as exc:
            message = full_disk_message(exc)
            if message is None:
                raise
            _reply({"error": message})
