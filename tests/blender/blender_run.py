"""Run a snippet under Blender's Python (the bpy wheel) in its own process, with its
own BLENDER_USER_RESOURCES, and return what it reports."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
RPNN = Path(sys.executable).with_name("rpnn")

PRELUDE = f"""
import json, sys
sys.path.insert(0, {str(REPO)!r})
sys.path.insert(0, {str(REPO / 'tests')!r})
sys.path.insert(0, {str(REPO / 'tests' / 'blender')!r})
import bpy

def report(**values):
    print("RESULT " + json.dumps(values), flush=True)
"""


def run_blender(code: str, tmp_path: Path, env: dict | None = None, timeout: float = 300) -> dict:
    resources = tmp_path / "blender_user_resources"
    resources.mkdir(exist_ok=True)
    script = tmp_path / "snippet.py"
    script.write_text(PRELUDE + textwrap.dedent(code))
    environment = {**os.environ, "BLENDER_USER_RESOURCES": str(resources), "RPNN_BACKEND": str(RPNN)}
    environment.update(env or {})
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=timeout,
                          env=environment, cwd=tmp_path)
    results = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not results:
        raise AssertionError(f"Blender snippet failed (exit {proc.returncode}):\n{proc.stdout[-3000:]}\n"
                             f"{proc.stderr[-3000:]}")
    return json.loads(results[-1][len("RESULT "):])
