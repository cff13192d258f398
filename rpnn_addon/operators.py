"""Operators: Render RPNN / Path Trace through the backend, Cycles reference, Compare.

`bpy.ops.rpnn.render(method=..., samples=N, filepath=...)` runs synchronously when
called from scripts or in background mode (`execute`); from the UI (`invoke`) the
backend runs as a separate process while a modal timer shows its progress in the
progress bar and status line, and Esc ends the process without touching any image.
"""

from __future__ import annotations

import json
import subprocess
from contextlib import contextmanager
from pathlib import Path

import bpy

from .backend import BackendError, BackendProcess, error_message
from .compositor import load_image, restore_compositor, show_in_compositor, show_in_image_editors
from .engine import BackendJob, backend_job, check_writable, run_backend, work_folder
from .export import ExportError
from .preferences import configured_backend
from .properties import METHODS

IMAGE_NAME = {"AUTO": "RPNN Render", "RPNN": "RPNN Render", "PATH_TRACE": "RPNN Path Trace"}


class _BackendRender:
    """A render into a file shown in the compositor; the export, command line and
    backend run are the render engine's (engine.py)."""

    def prepare(self, context: bpy.types.Context) -> BackendJob:
        self.output = Path(bpy.path.abspath(self.filepath)) if self.filepath else (
            work_folder(context.scene) / f"render_{self.method.lower()}.exr")
        job = backend_job(context, context.evaluated_depsgraph_get(), self.method, self.samples, self.output)
        for warning in job.warnings:
            self.report({"WARNING"}, warning)
        return job

    def finish(self, context: bpy.types.Context) -> None:
        image = load_image(self.output, IMAGE_NAME[self.method])
        for note in show_in_compositor(context.scene, image):
            self.report({"INFO"}, note)
        show_in_image_editors(image)
        context.scene.rpnn.last_render = str(self.output)
        context.scene.rpnn.metrics_valid = False
        self.report({"INFO"}, f"RPNN: rendered {self.output}")


class RPNN_OT_render(_BackendRender, bpy.types.Operator):
    """Render the scene's volumes with the RPNN backend (Esc cancels)"""

    bl_idname = "rpnn.render"
    bl_label = "Render RPNN"

    method: bpy.props.EnumProperty(name="Method", items=METHODS, default="RPNN")
    samples: bpy.props.IntProperty(name="Samples", default=0, min=0,
                                   description="Samples per pixel (0: the scene's RPNN setting)")
    filepath: bpy.props.StringProperty(name="File Path", subtype="FILE_PATH",
                                       description="Where the EXR goes (empty: the RPNN output folder)")

    _process: BackendProcess | None = None
    _timer = None

    def execute(self, context):
        printed = -1.0

        def show(progress) -> None:
            nonlocal printed
            if progress.fraction >= printed + 0.1:
                printed = progress.fraction
                print(f"RPNN: {progress.stage} {100 * printed:.0f}%", flush=True)

        try:
            run_backend(self.prepare(context), show)
            self.finish(context)
        except (BackendError, ExportError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return {"FINISHED"}

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        try:
            self._job = self.prepare(context)
            self._process = BackendProcess(self._job.command)
        except (BackendError, ExportError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        window_manager = context.window_manager
        self._timer = window_manager.event_timer_add(0.2, window=context.window)
        window_manager.progress_begin(0, 100)
        window_manager.modal_handler_add(self)
        context.workspace.status_text_set("RPNN: starting the backend... (Esc to cancel)")
        return {"RUNNING_MODAL"}

    def _end(self, context) -> None:
        window_manager = context.window_manager
        if self._timer is not None:
            window_manager.event_timer_remove(self._timer)
            self._timer = None
        window_manager.progress_end()
        context.workspace.status_text_set(None)

    def modal(self, context, event):
        process = self._process
        if event.type == "ESC":
            process.cancel([self._job.output])
            self._end(context)
            self.report({"WARNING"}, "RPNN: render cancelled")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        progress = process.progress
        context.window_manager.progress_update(int(100 * progress.fraction))
        context.workspace.status_text_set(f"RPNN {progress.stage}: {100 * progress.fraction:.0f}% (Esc to cancel)")
        if process.poll() is None:
            return {"RUNNING_MODAL"}
        self._end(context)
        if process.wait() != 0:
            self.report({"ERROR"}, process.error_message())
            return {"CANCELLED"}
        self.finish(context)
        return {"FINISHED"}


@contextmanager
def _temporarily(changes: list[tuple[object, str, object]]):
    """Set attributes for the duration of the block and restore them after, both in
    list order (a file format before its colour depth, whose valid values depend on it)."""
    saved = [(owner, name, getattr(owner, name)) for owner, name, _ in changes]
    try:
        for owner, name, value in changes:
            setattr(owner, name, value)
        yield
    finally:
        for owner, name, value in saved:
            setattr(owner, name, value)


def cycles_reference_settings(scene: bpy.types.Scene, samples: int, bounces: int, path: Path) -> list:
    """What makes a Cycles render a fair, linear reference (docs/cycles-reference.md)."""
    render = scene.render
    changes = [
        (render, "engine", "CYCLES"), (render, "use_compositing", False), (render, "film_transparent", False),
        (render, "filepath", str(path)),
        (render.image_settings, "file_format", "OPEN_EXR"), (render.image_settings, "color_depth", "32"),
        (render.image_settings, "color_mode", "RGBA"),
        (scene.view_settings, "view_transform", "Standard"), (scene.view_settings, "look", "None"),
        (scene.view_settings, "exposure", 0.0), (scene.view_settings, "gamma", 1.0),
        (scene.cycles, "samples", samples), (scene.cycles, "use_denoising", False),
        (scene.cycles, "use_adaptive_sampling", False), (scene.cycles, "sample_clamp_direct", 0.0),
        (scene.cycles, "sample_clamp_indirect", 0.0), (scene.cycles, "volume_bounces", bounces),
        (scene.cycles, "max_bounces", max(bounces, scene.cycles.max_bounces)),
        (scene.cycles, "pixel_filter_type", "BOX"), (scene.cycles, "filter_width", 1.0),
    ]
    for obj in scene.objects:
        if obj.type == "VOLUME":
            changes += [(obj.data.render, "precision", "FULL"), (obj.data.render, "clipping", 0.0)]
    return changes


class RPNN_OT_render_cycles_reference(bpy.types.Operator):
    """Render the same scene with Cycles as an independent reference (linear EXR, no denoising)"""

    bl_idname = "rpnn.render_cycles_reference"
    bl_label = "Render Cycles Reference"

    samples: bpy.props.IntProperty(name="Samples", default=0, min=0,
                                   description="Samples per pixel (0: the scene's Reference Samples)")
    filepath: bpy.props.StringProperty(name="File Path", subtype="FILE_PATH")

    def execute(self, context):
        scene = context.scene
        settings = scene.rpnn
        path = Path(bpy.path.abspath(self.filepath)) if self.filepath else work_folder(scene) / "cycles_reference.exr"
        try:
            check_writable(path)
        except BackendError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        samples = self.samples or settings.reference_samples
        with _temporarily(cycles_reference_settings(scene, samples, settings.max_bounces, path)):
            bpy.ops.render.render(write_still=True)
        image = load_image(path, "RPNN Cycles Reference")
        show_in_image_editors(image)
        settings.last_reference = str(path)
        settings.metrics_valid = False
        self.report({"INFO"}, f"RPNN: Cycles reference written to {path}")
        return {"FINISHED"}


class RPNN_OT_compare(bpy.types.Operator):
    """Compare the last RPNN render with the Cycles reference (relMSE, FLIP, mean ratio)"""

    bl_idname = "rpnn.compare"
    bl_label = "Compare"

    def execute(self, context):
        settings = context.scene.rpnn
        test, reference = Path(settings.last_render), Path(settings.last_reference)
        if not settings.last_render or not test.is_file():
            self.report({"ERROR"}, "no RPNN render to compare: click Render RPNN first")
            return {"CANCELLED"}
        if not settings.last_reference or not reference.is_file():
            self.report({"ERROR"}, "no Cycles reference to compare against: click Render Cycles Reference first")
            return {"CANCELLED"}
        diff = test.with_name(test.stem + "_difference.exr")
        try:
            command = [*configured_backend(context), "compare", str(test), str(reference), "--json",
                       "--diff", str(diff)]
            proc = subprocess.run(command, capture_output=True, text=True, timeout=600)
        except (BackendError, OSError, subprocess.TimeoutExpired) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        if proc.returncode != 0:
            self.report({"ERROR"}, error_message(proc.stderr.splitlines(), proc.returncode))
            return {"CANCELLED"}
        metrics = json.loads(proc.stdout.strip().splitlines()[-1])
        settings.relmse, settings.flip, settings.mean_ratio = metrics["relmse"], metrics["flip"], metrics["mean_ratio"]
        settings.metrics_valid = True
        show_in_image_editors(load_image(diff, "RPNN Difference"))
        self.report({"INFO"}, f"relMSE {metrics['relmse']:.4g}, FLIP {metrics['flip']:.4f}, "
                              f"mean ratio {metrics['mean_ratio']:.4f}")
        return {"FINISHED"}


class RPNN_OT_restore_compositor(bpy.types.Operator):
    """Switch the compositor back to the node group used before RPNN's result was shown"""

    bl_idname = "rpnn.restore_compositor"
    bl_label = "Restore Compositor"

    def execute(self, context):
        if not restore_compositor(context.scene):
            self.report({"INFO"}, "nothing to restore")
            return {"CANCELLED"}
        return {"FINISHED"}


CLASSES = (RPNN_OT_render, RPNN_OT_render_cycles_reference, RPNN_OT_compare, RPNN_OT_restore_compositor)
