"""Run Cycles on a scene file in a separate Blender process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from ..errors import RpnnError
from ..scene import schema
from ..scene.format import SceneFile

SCRIPT = Path(__file__).with_name("blender_scene.py")


@dataclass
class CyclesRender:
    seconds: float  # wall time of bpy.ops.render.render (scene sync + sampling), no process start


def blender_command() -> list[str]:
    """How to start Blender's Python: $RPNN_BLENDER (a `blender` executable), else this
    interpreter, which has the `bpy` wheel in the project's environment."""
    blender = os.environ.get("RPNN_BLENDER")
    if blender:
        return [blender, "--background", "--factory-startup", "--python", os.fspath(SCRIPT), "--"]
    return [sys.executable, os.fspath(SCRIPT)]


def resolved_scene_json(scene: SceneFile) -> dict:
    """The scene file with absolute VDB and sky map paths, as the Blender script reads it."""
    try:
        source = schema.read_scene(scene.path)
    except schema.SceneFormatError as exc:
        raise RpnnError(exc.problem, exc.fix) from exc
    for volume, spec in zip(source.volumes, scene.volumes):
        volume.vdb = os.fspath(spec.vdb.resolve())
    if scene.sky_map is not None:
        source.sky.map = os.fspath(scene.sky_map.resolve())
    return schema.to_dict(source)


def render_with_cycles(scene: SceneFile, output: Path, samples: int, max_bounces: int, threads: int,
                       seed: int = 0, timeout: float | None = None, denoise: bool = False,
                       adaptive: bool = False) -> CyclesRender:
    """Render with Cycles; `denoise` (OIDN, albedo + normal passes) and `adaptive`
    (adaptive sampling) are the benchmark's artist settings, off for references."""
    with tempfile.TemporaryDirectory() as tmp:
        scene_json = Path(tmp) / "scene.json"
        scene_json.write_text(json.dumps(resolved_scene_json(scene)))
        command = blender_command() + [os.fspath(scene_json), os.fspath(Path(output).resolve()),
                                       "--samples", str(samples), "--seed", str(seed),
                                       "--max-bounces", str(max_bounces), "--threads", str(threads)]
        command += ["--denoise"] * denoise + ["--adaptive"] * adaptive
        proc = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    marker = [line for line in proc.stdout.splitlines() if line.startswith("RPNN_CYCLES ")]
    if proc.returncode != 0 or not marker:
        tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-15:])
        raise RpnnError(f"Cycles reference render failed (exit {proc.returncode}):\n{tail}",
                        "check that the bpy wheel is installed (make venv) or set RPNN_BLENDER to a Blender 5.0 binary")
    return CyclesRender(seconds=json.loads(marker[-1][len("RPNN_CYCLES "):])["seconds"])
