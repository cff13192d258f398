"""The RPNN render engine and the one code path it shares with `bpy.ops.rpnn.render`.

A frame: export the scene as the depsgraph evaluated it, have the backend render it in a
separate process (`rpnn serve`, kept for the next frames; JSON progress lines; a cancel
ends it, and it writes nothing then), and copy the EXR's channels into the Render
Result's passes.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import bpy
import numpy as np

from .backend import BackendError, BackendProcess, BackendServer, Progress
from .export import ExportError, export_scene
from .preferences import configured_backend

BACKEND_METHOD = {"AUTO": "auto", "RPNN": "rpnn", "PATH_TRACE": "path_trace"}
# Render passes beside Combined: (pass name, channels, channel ids, type, the backend EXR's channel prefix).
PASSES = (("RPNN Direct", 3, "RGB", "COLOR", "direct"),
          ("RPNN Multiple", 3, "RGB", "COLOR", "multiple"),
          ("RPNN Fallback", 1, "X", "VALUE", "fallback"))


def work_folder(scene: bpy.types.Scene) -> Path:
    base = bpy.path.abspath(scene.rpnn.output_dir) if scene.rpnn.output_dir else (
        bpy.app.tempdir or tempfile.gettempdir())
    folder = Path(base) / "rpnn" / bpy.path.clean_name(scene.name)
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def check_writable(path: Path) -> None:
    if path.is_dir():
        raise BackendError(f"the output path '{path}' is a folder: give a file path such as {path / 'render.exr'}")
    if not path.parent.is_dir():
        raise BackendError(f"the output folder '{path.parent}' does not exist: create it or choose another file")
    probe = path.parent / f".rpnn-write-test-{time.monotonic_ns()}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise BackendError(f"cannot write to '{path.parent}' ({exc.strerror}): choose a writable output file") from exc


class _EvaluatedScene:
    """The scene with its objects, camera and world as the depsgraph evaluated them: the
    originals keep the values of the frame the UI shows, not of the frame rendered."""

    def __init__(self, depsgraph: bpy.types.Depsgraph) -> None:
        self._scene = depsgraph.scene
        self._depsgraph = depsgraph

    def _evaluated(self, datablock):
        return None if datablock is None else datablock.evaluated_get(self._depsgraph)

    @property
    def objects(self) -> list[bpy.types.Object]:
        return [obj.evaluated_get(self._depsgraph) for obj in self._scene.objects]

    @property
    def camera(self) -> bpy.types.Object | None:
        return self._evaluated(self._scene.camera)

    @property
    def world(self) -> bpy.types.World | None:
        return self._evaluated(self._scene.world)

    def __getattr__(self, name: str):
        return getattr(self._scene, name)


class _EvaluatedContext:
    """What export_scene reads from a context, at the depsgraph's frame."""

    def __init__(self, depsgraph: bpy.types.Depsgraph) -> None:
        self.scene = _EvaluatedScene(depsgraph)
        self.view_layer = depsgraph.view_layer_eval  # an evaluated object's visibility is known to this one only
        self._depsgraph = depsgraph

    def evaluated_depsgraph_get(self) -> bpy.types.Depsgraph:
        return self._depsgraph


@dataclass
class BackendJob:
    backend: list[str]  # the backend's command
    arguments: list[str]  # of `rpnn render`
    output: Path
    warnings: list[str]

    @property
    def command(self) -> list[str]:
        return [*self.backend, "render", *self.arguments]


def backend_job(context: bpy.types.Context, depsgraph: bpy.types.Depsgraph, method: str, samples: int,
                output: Path) -> BackendJob:
    """Export the scene at the depsgraph's frame and build the backend's command line.
    `method` is a key of BACKEND_METHOD; `samples` 0 takes the scene's setting."""
    scene = depsgraph.scene
    settings = scene.rpnn
    samples = samples if samples > 0 else settings.samples
    check_writable(output)
    seed = settings.seed + (scene.frame_current if settings.use_animated_seed else 0)
    result = export_scene(_EvaluatedContext(depsgraph), work_folder(scene) / "export", BACKEND_METHOD[method],
                          samples, seed, settings.max_bounces, sky_bake_width=settings.sky_bake_width)
    arguments = [str(result.scene_path), "-o", str(output), "--method", BACKEND_METHOD[method],
                 "--samples", str(samples), "--progress", "lines"]
    if settings.denoise:
        arguments += ["--denoise", "oidn"]
    if method != "PATH_TRACE":
        bounces = "auto" if settings.explicit_bounces_auto else str(settings.explicit_bounces)
        arguments += ["--explicit-bounces", bounces]
        if settings.model:
            arguments += ["--model", bpy.path.abspath(settings.model)]
    return BackendJob(configured_backend(context), arguments, output, result.warnings)


def run_backend(job: BackendJob, progress: Callable[[Progress], None]) -> None:
    """Run the job's backend to its end in a process of its own, reporting `progress` (the
    synchronous `bpy.ops.rpnn.render` of scripts: nothing to poll for Esc). Any exception
    here, a KeyboardInterrupt included, ends the process, which then writes nothing."""
    process = BackendProcess(job.command)
    try:
        while process.poll() is None:
            progress(process.progress)
            time.sleep(0.05)
    except BaseException:
        process.cancel([job.output])
        raise
    if process.wait() != 0:
        raise BackendError(process.error_message())


# The engine's backend, kept from frame to frame of a render job (ended on render_complete / render_cancel):
# one process per frame spends most of a small frame's time starting (docs/blender.md).
_server: BackendServer | None = None


def close_server() -> None:
    global _server
    if _server is not None:
        _server.close()
        _server = None


def run_frame(job: BackendJob, cancelled: Callable[[], bool], progress: Callable[[Progress], None]) -> bool:
    """The job through the kept backend process (started if there is none), polling
    `cancelled` and reporting `progress`; False when cancelled (the process is ended and
    has written nothing)."""
    global _server
    if _server is None or _server.poll() is not None or _server.backend != job.backend:
        close_server()
        _server = BackendServer(job.backend)
    server = _server
    try:
        server.submit(job.arguments)
        while (reply := server.reply()) is None:
            if server.poll() is not None:
                _server = None
                raise BackendError(server.error_message())
            if cancelled():
                server.cancel([job.output])
                _server = None
                return False
            progress(server.progress)
            time.sleep(0.05)
    except BaseException:  # a server left mid-job would answer the next frame with this one's reply
        server.cancel([job.output])
        _server = None
        raise
    if "error" in reply:
        raise BackendError(reply["error"])
    return True


def read_exr_channels(path: Path) -> dict[str, np.ndarray]:
    """Every channel of an EXR as an (H, W) float32 array, through the OpenImageIO
    bundled with Blender (the add-on never imports the backend)."""
    bpy.utils.expose_bundled_modules()
    import OpenImageIO

    image = OpenImageIO.ImageInput.open(str(path))
    if image is None:
        raise BackendError(f"the backend's image '{path}' cannot be read ({OpenImageIO.geterror()}): render again")
    try:
        spec = image.spec()
        pixels = image.read_image(0, 0, 0, spec.nchannels, "float")
    finally:
        image.close()
    return {name: pixels[..., i] for i, name in enumerate(spec.channelnames)}


def update_render_passes(engine: bpy.types.RenderEngine, scene: bpy.types.Scene,
                         layer: bpy.types.ViewLayer) -> None:
    engine.register_pass(scene, layer, "Combined", 4, "RGBA", "COLOR")
    for name, channels, ids, kind, _ in PASSES:
        engine.register_pass(scene, layer, name, channels, ids, kind)


def _channel_names(prefix: str, ids: str) -> list[str]:
    """The backend EXR's channels of a pass: 'fallback', or 'direct_R', 'direct_G', ..."""
    return [prefix] if len(ids) == 1 else [f"{prefix}_{c}" for c in ids]


def _pass_pixels(channels: dict, names: list[str]):
    """(H*W, C) pixels of the named channels, bottom row first as Blender stores them."""
    planes = np.stack([channels[name] for name in names], axis=-1)[::-1]
    return np.ascontiguousarray(planes.reshape(-1, len(names)))


def cancel_requested(engine: bpy.types.RenderEngine) -> bool:
    """Esc in the UI (a module function: RNA methods cannot be overridden, so tests replace this)."""
    return engine.test_break()


def _fail(engine: bpy.types.RenderEngine, message: str) -> None:
    """The render's error: shown in the Render Result, and reported (which stops an animation)."""
    engine.error_set(f"RPNN: {message}")
    engine.report({"ERROR"}, f"RPNN: {message}")


def render(engine: bpy.types.RenderEngine, depsgraph: bpy.types.Depsgraph) -> None:
    """RenderEngine.render: one frame through the backend into the Render Result. An
    error is the engine's ERROR report (it stops an animation); Esc ends the backend."""
    scene = depsgraph.scene
    try:
        job = backend_job(bpy.context, depsgraph, scene.rpnn.method, 0, work_folder(scene) / "engine.exr")
    except (BackendError, ExportError) as exc:
        return _fail(engine, str(exc))
    for warning in job.warnings:
        engine.report({"WARNING"}, f"RPNN: {warning}")

    def show(progress: Progress) -> None:
        engine.update_progress(progress.fraction)
        engine.update_stats("RPNN", f"Frame {scene.frame_current} | {progress.stage or 'starting'} "
                                    f"{100 * progress.fraction:.0f}%")

    try:
        if not run_frame(job, lambda: cancel_requested(engine), show):
            engine.report({"WARNING"}, "RPNN: render cancelled")
            return
        channels = read_exr_channels(job.output)
    except BackendError as exc:
        return _fail(engine, str(exc))
    height, width = channels["R"].shape
    if (width, height) != (engine.resolution_x, engine.resolution_y):
        return _fail(engine, f"the backend rendered {width}x{height}, Blender expects {engine.resolution_x}x"
                             f"{engine.resolution_y}: turn off the Render Region (RPNN renders whole frames)")
    for name, channel_count, ids, _, _ in PASSES:
        engine.add_pass(name, channel_count, ids, layer=depsgraph.view_layer.name)
    result = engine.begin_result(0, 0, width, height, layer=depsgraph.view_layer.name)
    layer = result.layers[0]
    layer.passes["Combined"].rect = _pass_pixels(channels, list("RGBA"))
    missing = []
    for name, _, ids, _, prefix in PASSES:
        names = _channel_names(prefix, ids)
        if all(n in channels for n in names):
            layer.passes[name].rect = _pass_pixels(channels, names)
        else:  # a path-traced frame has no RPNN parts
            missing.append(name)
    engine.end_result(result)
    if missing and scene.rpnn.method != "PATH_TRACE":
        engine.report({"INFO"}, f"RPNN: the frame was path-traced, so {', '.join(missing)} stay black")
