"""The RPNN render engine (F12, Ctrl+F12, `blender -b -a`), headless with the bpy wheel."""

import json
import os
import sys
from pathlib import Path

import numpy as np

from blender_run import RPNN, run_blender
from rpnn.image_io import read_channel, read_exr

ENGINE = """
        import rpnn_addon
        from scene_builders import *
        rpnn_addon.register()

        def attempt(**kwargs):
            try:
                return sorted(bpy.ops.render.render(**kwargs)), ""
            except RuntimeError as exc:
                return ["ERROR"], str(exc)
"""
# Makes basic_scene's cloud one the shipped models were trained for.
IN_MODEL_DOMAIN = """
        node = volume.active_material.node_tree.nodes["Principled Volume"]
        node.inputs["Anisotropy"].default_value = 0.857
        node.inputs["Color"].default_value = (0.99, 0.99, 0.99, 1.0)
        node.inputs["Density"].default_value = 30.0
        scene.world = None
"""


def _backend_exr(work: Path) -> Path:
    return work / "rpnn" / "Scene" / "engine.exr"


def test_engine_is_listed_and_shares_cycles_material_world_light_panels(tmp_path):
    result = run_blender("""
        import rpnn_addon
        rpnn_addon.register()
        bpy.context.scene.render.engine = "RPNN"  # refused unless registered
        engine = bpy.context.scene.render.engine, bpy.types.RenderEngine.bl_rna_get_subclass_py("RPNN").bl_label
        names = ["CYCLES_MATERIAL_PT_volume", "CYCLES_WORLD_PT_surface", "NODE_CYCLES_LIGHT_PT_light",
                 "CYCLES_RENDER_PT_sampling", "CYCLES_RENDER_PT_light_paths"]
        shown = {name: "RPNN" in getattr(bpy.types, name).COMPAT_ENGINES for name in names}
        rpnn_addon.unregister()
        after = {name: "RPNN" in getattr(bpy.types, name).COMPAT_ENGINES for name in names}
        report(engine=engine, shown=shown, after=after)
    """, tmp_path)
    assert result["engine"] == ["RPNN", "RPNN Clouds"]
    shown = result["shown"]
    assert shown["CYCLES_MATERIAL_PT_volume"] and shown["CYCLES_WORLD_PT_surface"]
    assert shown["NODE_CYCLES_LIGHT_PT_light"]
    # Cycles' panels share one COMPAT_ENGINES set: its render settings must not appear for RPNN.
    assert not shown["CYCLES_RENDER_PT_sampling"] and not shown["CYCLES_RENDER_PT_light_paths"]
    assert not any(result["after"].values())


def test_still_render_result_equals_the_backends_exr(tmp_path):
    out = tmp_path / "still.exr"
    result = run_blender(ENGINE + f"""
        scene, volume = basic_scene({str(tmp_path)!r})
        exr_output(scene, {str(out)!r}, {str(tmp_path)!r})
        scene.rpnn.method = "PATH_TRACE"
        scene.rpnn.samples = 2
        report(default_method=type(scene.rpnn).bl_rna.properties["method"].default, status=attempt(write_still=True))
    """, tmp_path)
    assert result["status"][0] == ["FINISHED"], result
    assert result["default_method"] == "AUTO"
    written, backend = read_exr(out), read_exr(_backend_exr(tmp_path))
    assert backend.shape == (16, 24, 4) and backend[..., 3].max() > 0.5
    # Blender's row order is bottom-up; a flipped or shifted copy would differ here.
    assert np.abs(backend - backend[::-1]).max() > 1e-3
    np.testing.assert_array_equal(written, backend)


def test_passes_reach_the_compositor_and_sum_to_combined(tmp_path):
    passes = tmp_path / "passes"
    result = run_blender(ENGINE + f"""
        scene, volume = basic_scene({str(tmp_path)!r})
""" + IN_MODEL_DOMAIN + f"""
        exr_output(scene, {str(tmp_path / 'main.exr')!r}, {str(tmp_path)!r})
        scene.rpnn.method = "RPNN"
        scene.rpnn.samples = 2
        # Render Layers -> File Output: one EXR per pass, as an artist saves them.
        group = bpy.data.node_groups.new("passes", "CompositorNodeTree")
        group.interface.new_socket(name="Image", in_out="OUTPUT", socket_type="NodeSocketColor")
        layers = group.nodes.new("CompositorNodeRLayers")
        layers.scene = scene
        group.links.new(layers.outputs["Image"], group.nodes.new("NodeGroupOutput").inputs[0])
        files = group.nodes.new("CompositorNodeOutputFile")
        files.format.media_type = "IMAGE"
        files.format.file_format = "OPEN_EXR"
        files.format.color_depth = "32"
        files.directory = {str(passes)!r} + "/"
        files.file_name = "pass_"
        for name, kind in (("Image", "RGBA"), ("RPNN Direct", "RGBA"), ("RPNN Multiple", "RGBA"),
                           ("RPNN Fallback", "FLOAT")):
            files.file_output_items.new(kind, name)
            group.links.new(layers.outputs[name], files.inputs[name])
        scene.compositing_node_group = group
        report(status=attempt(write_still=True), sockets=[o.name for o in layers.outputs if o.enabled])
    """, tmp_path)
    assert result["status"][0] == ["FINISHED"], result
    assert {"RPNN Direct", "RPNN Multiple", "RPNN Fallback"} <= set(result["sockets"])
    files = {path.stem.removeprefix("pass_"): read_exr(path) for path in passes.glob("pass_*.exr")}
    combined, direct, multiple = files["Image"], files["RPNN Direct"], files["RPNN Multiple"]
    backend = _backend_exr(tmp_path)
    np.testing.assert_array_equal(combined, read_exr(backend))
    # Combined = direct (path-traced first scattering + sky) + the network's multiple scattering.
    np.testing.assert_allclose(direct[..., :3] + multiple[..., :3], combined[..., :3], rtol=1e-5, atol=1e-6)
    assert multiple[..., :3].max() > 0.05 and direct[..., :3].max() > 0.005  # both parts carry light
    np.testing.assert_array_equal(direct[..., 0], read_channel(backend, "direct_R"))
    np.testing.assert_array_equal(files["RPNN Fallback"][..., 0], read_channel(backend, "fallback"))


def test_multilayer_exr_output_carries_the_passes(tmp_path):
    import OpenEXR

    out = tmp_path / "layers.exr"
    result = run_blender(ENGINE + f"""
        scene, volume = basic_scene({str(tmp_path)!r})
""" + IN_MODEL_DOMAIN + f"""
        exr_output(scene, {str(out)!r}, {str(tmp_path)!r})
        scene.render.image_settings.media_type = "MULTI_LAYER_IMAGE"
        scene.render.image_settings.file_format = "OPEN_EXR_MULTILAYER"
        scene.rpnn.method = "RPNN"
        scene.rpnn.samples = 2
        report(status=attempt(write_still=True))
    """, tmp_path)
    assert result["status"][0] == ["FINISHED"], result
    layers = {}
    for part in OpenEXR.File(str(out)).parts:
        (channel, values), = part.channels.items()
        layers[part.name().removeprefix("ViewLayer.")] = values.pixels
    assert {"Combined", "RPNN Direct", "RPNN Multiple", "RPNN Fallback"} <= set(layers)
    backend = read_exr(_backend_exr(tmp_path))
    # Blender writes rows bottom-up like the backend's EXR: the same pixels, passes summing to Combined.
    np.testing.assert_array_equal(layers["Combined"], backend)
    np.testing.assert_allclose(layers["RPNN Direct"][..., :3] + layers["RPNN Multiple"][..., :3],
                               layers["Combined"][..., :3], rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(layers["RPNN Fallback"], read_channel(_backend_exr(tmp_path), "fallback"))


def test_vdb_sequence_animation_writes_a_file_per_frame(tmp_path):
    result = run_blender(ENGINE + f"""
        import numpy as np
        from rpnn.volume.vdb import write_float_grid
        scene = empty_scene()
        axis = np.linspace(-1, 1, 16)
        x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
        for frame in (1, 2, 3):  # a ball drifting along +x
            ball = np.clip(1.2 - 2.5 * np.sqrt((x - 0.25 * (frame - 2)) ** 2 + y * y + z * z), 0, 1)
            write_float_grid({str(tmp_path)!r} + f"/seq_{{frame:04d}}.vdb", "density", ball.astype(np.float32),
                             voxel_size=0.1)
        volume = add_volume(scene, {str(tmp_path / 'seq_0001.vdb')!r}, location=(-0.8, -0.8, -0.8))
        volume.data.is_sequence = True
        volume.data.frame_duration = 3
        add_sun(scene, rotation_deg=(40, 0, 30))
        add_camera(scene, resolution=(24, 16))
        exr_output(scene, {str(tmp_path / 'frames' / 'f_')!r}, {str(tmp_path)!r})
        scene.rpnn.method = "PATH_TRACE"
        scene.rpnn.samples = 2
        scene.frame_start, scene.frame_end = 1, 3
        report(status=attempt(animation=True), frame=scene.frame_current)
    """, tmp_path)
    assert result["status"][0] == ["FINISHED"], result
    frames = [read_exr(tmp_path / "frames" / f"f_{n:04d}.exr") for n in (1, 2, 3)]
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == ["f_0001.exr", "f_0002.exr", "f_0003.exr"]
    # The cloud moves: alpha's centre of mass shifts to the right frame by frame.
    columns = np.arange(24)
    centres = [float((f[..., 3].sum(axis=0) * columns).sum() / f[..., 3].sum()) for f in frames]
    assert centres[0] < centres[1] - 0.5 < centres[2] - 1.0, centres


FAKE_BACKEND = """
import json, shutil, sys
from pathlib import Path
import numpy as np
from rpnn.image_io import write_exr
if "--version" in sys.argv:
    print("rpnn 0.0-fake"); sys.exit(0)
here = Path(sys.argv[0]).parent
with open(here / "starts", "a") as starts:
    starts.write(" ".join(sys.argv[1:]) + "\\n")
copies = here / "scenes"
copies.mkdir(exist_ok=True)
for line in sys.stdin:  # `rpnn serve`: one request per line, one JSON reply each
    argv = json.loads(line)
    scene, out = Path(argv[0]), Path(argv[argv.index("-o") + 1])
    data = json.loads(scene.read_text())
    shutil.copy(scene, copies / f"scene_{len(list(copies.iterdir())):02d}.json")
    width, height = data["camera"]["resolution"]
    write_exr(out, np.ones((height, width, 4), np.float32))
    print(json.dumps({"output": str(out)}), flush=True)
"""


def _fake_backend(tmp_path: Path) -> Path:
    """FAKE_BACKEND as an executable in tmp_path (to pass as RPNN_BACKEND)."""
    fake = tmp_path / "fake-rpnn"
    fake.write_text(f"#!{sys.executable}\n" + FAKE_BACKEND)
    fake.chmod(0o755)
    return fake


def test_animated_camera_sun_and_world_reach_each_frames_export(tmp_path):
    fake = _fake_backend(tmp_path)
    result = run_blender(ENGINE + f"""
        import math
        scene, volume = path_traced_frames_scene({str(tmp_path)!r})
        sun = next(o for o in scene.objects if o.type == "LIGHT")
        background = scene.world.node_tree.nodes["Background"].inputs["Strength"]
        for frame, x, angle, strength in ((1, 0.0, 0.0, 1.0), (3, 2.0, 90.0, 3.0)):
            scene.camera.location.x = x
            scene.camera.keyframe_insert("location", index=0, frame=frame)
            sun.rotation_euler = (math.radians(angle), 0.0, 0.0)
            sun.keyframe_insert("rotation_euler", frame=frame)
            background.default_value = strength
            background.keyframe_insert("default_value", frame=frame)
        scene.frame_set(1)  # the UI's frame: the originals hold its values while frames 1..3 render
        scene.frame_start, scene.frame_end = 1, 3
        report(status=attempt(animation=True))
    """, tmp_path, env={"RPNN_BACKEND": str(fake)})
    assert result["status"][0] == ["FINISHED"], result
    scenes = [json.loads(p.read_text()) for p in sorted((tmp_path / "scenes").glob("scene_*.json"))]
    assert len(scenes) == 3
    assert (tmp_path / "starts").read_text().splitlines() == ["serve"]  # one backend process for all frames
    camera_x = [s["camera"]["camera_to_world"][0][3] for s in scenes]
    sky = [s["sky"]["radiance"][0] for s in scenes]
    sun_z = [s["suns"][0]["direction"][2] for s in scenes]
    # Bezier keys: halfway in time is halfway in value.
    np.testing.assert_allclose(camera_x, [0.0, 1.0, 2.0], atol=1e-5)
    np.testing.assert_allclose(sky, np.array([1.0, 2.0, 3.0]) * 0.1, atol=1e-5)
    np.testing.assert_allclose(sun_z, [-1.0, -np.cos(np.radians(45)), 0.0], atol=1e-5)


PID_WRAPPER = """
import os, sys
from pathlib import Path
Path(sys.argv[0]).with_name("backend.pid").write_text(str(os.getpid()))
os.execv({rpnn!r}, [{rpnn!r}, *sys.argv[1:]])
"""


def test_cancel_ends_the_backend_and_leaves_no_file(tmp_path):
    wrapper = tmp_path / "rpnn-pid"
    wrapper.write_text(f"#!{sys.executable}\n" + PID_WRAPPER.format(rpnn=str(RPNN)))
    wrapper.chmod(0o755)
    result = run_blender(ENGINE + f"""
        import time
        from pathlib import Path
        scene, volume = basic_scene({str(tmp_path)!r})
        exr_output(scene, {str(tmp_path / 'cancelled.exr')!r}, {str(tmp_path)!r})
        scene.rpnn.method = "PATH_TRACE"
        scene.rpnn.samples = 200000  # minutes of work
        pid_file = Path({str(tmp_path / 'backend.pid')!r})
        started = []

        def escape(engine):  # Esc, once the backend is running
            if pid_file.exists() and not started:
                started.append(time.monotonic())
            return bool(started) and time.monotonic() - started[0] > 2.0
        rpnn_addon.engine.cancel_requested = escape
        status = attempt(write_still=False)
        report(status=status, after_cancel=time.monotonic() - started[0] if started else None)
    """, tmp_path, env={"RPNN_BACKEND": str(wrapper)})
    assert result["status"][0] == ["FINISHED"], result
    assert result["after_cancel"] is not None and result["after_cancel"] < 15.0
    pid = int((tmp_path / "backend.pid").read_text())
    try:
        os.kill(pid, 0)
        alive = True
    except ProcessLookupError:
        alive = False
    assert not alive
    work = tmp_path / "rpnn" / "Scene"
    assert not _backend_exr(tmp_path).exists()
    assert [p.name for p in work.iterdir() if p.name != "export"] == []  # no temporary file either


def test_errors_reach_the_user_as_the_engines_report_and_stop_the_animation(tmp_path):
    result = run_blender(ENGINE + f"""
        scene, volume = basic_scene({str(tmp_path)!r})
        exr_output(scene, {str(tmp_path / 'frames' / 'f_')!r}, {str(tmp_path)!r})
        scene.frame_start, scene.frame_end = 1, 3
        scene.rpnn.method = "PATH_TRACE"
        node = volume.active_material.node_tree.nodes["Principled Volume"]
        node.inputs["Density Attribute"].default_value = "heat"
        export_error = attempt(animation=True)
        node.inputs["Density Attribute"].default_value = "density"
        scene.rpnn.method = "RPNN"
        node.inputs["Anisotropy"].default_value = 0.97  # beyond every shipped model's g
        backend_error = attempt(animation=True)
        report(export_error=export_error, backend_error=backend_error, alive=bpy.context.scene is not None)
    """, tmp_path)
    status, message = result["export_error"]
    assert status == ["ERROR"] and "RPNN: volume 'cloud' has no grid named 'heat'" in message, result
    status, message = result["backend_error"]
    assert status == ["ERROR"] and "trained for Henyey-Greenstein" in message, result
    assert "Traceback" not in message and result["alive"]
    assert not (tmp_path / "frames").exists()  # the first frame failed: nothing written, no later frame tried


def test_sample_vdb_sequence_renders_headless_through_the_engine(tmp_path):
    import subprocess

    from blender_run import REPO

    env = {**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "res"), "RPNN_BACKEND": str(RPNN)}
    made = subprocess.run([sys.executable, str(REPO / "samples" / "make_vdb_sequence.py"), "--out", str(tmp_path),
                           "--frames", "3", "--grid", "24", "--resolution", "24", "16", "--samples", "1"],
                          capture_output=True, text=True, env=env, timeout=300)
    assert made.returncode == 0, made.stdout + made.stderr
    assert sorted(p.name for p in tmp_path.glob("cloud_*.vdb")) == [f"cloud_000{n}.vdb" for n in (1, 2, 3)]
    rendered = subprocess.run([sys.executable, str(REPO / "samples" / "render_rpnn.py"), "--blend",
                               str(tmp_path / "sequence.blend"), "--animation"],
                              capture_output=True, text=True, env=env, timeout=300)
    assert rendered.returncode == 0, rendered.stdout + rendered.stderr
    assert "3 frames, seconds per frame" in rendered.stdout
    frames = [read_exr(tmp_path / "frames" / f"000{n}.exr") for n in (1, 2, 3)]
    assert all(f.shape == (16, 24, 4) and f[..., 3].max() > 0.3 for f in frames)
    assert np.abs(frames[0][..., 3] - frames[2][..., 3]).max() > 0.05  # the cloud drifted


# A world that needs a bake: red grows with the direction's z, green with its x, blue constant.
GRADIENT_WORLD = """
        tree = scene.world.node_tree
        coordinates = tree.nodes.new("ShaderNodeTexCoord")  # a world's Generated is the ray's direction
        xyz = tree.nodes.new("ShaderNodeSeparateXYZ")
        tree.links.new(coordinates.outputs["Generated"], xyz.inputs[0])
        combine = tree.nodes.new("ShaderNodeCombineColor")
        for axis, channel in (("Z", "Red"), ("X", "Green")):
            ramp = tree.nodes.new("ShaderNodeMath")
            ramp.operation = "MULTIPLY_ADD"
            ramp.inputs[1].default_value, ramp.inputs[2].default_value = 0.4, 0.5
            tree.links.new(xyz.outputs[axis], ramp.inputs[0])
            tree.links.new(ramp.outputs[0], combine.inputs[channel])
        combine.inputs["Blue"].default_value = 0.3
        tree.links.new(combine.outputs["Color"], tree.nodes["Background"].inputs["Color"])
"""


def _gradient_sky(directions: np.ndarray) -> np.ndarray:
    return np.stack([0.5 + 0.4 * directions[..., 2], 0.5 + 0.4 * directions[..., 0],
                     np.full(directions.shape[:-1], 0.3)], axis=-1)


def test_a_baked_world_lights_the_frame_rendered_through_the_engine(tmp_path):
    out = tmp_path / "sky.exr"
    result = run_blender(ENGINE + f"""
        scene, volume = basic_scene({str(tmp_path)!r}, resolution=(32, 24))
        bpy.data.objects.remove(next(o for o in scene.objects if o.type == "LIGHT"))  # the sky alone lights it
""" + GRADIENT_WORLD + f"""
        exr_output(scene, {str(out)!r}, {str(tmp_path)!r})
        scene.rpnn.method = "PATH_TRACE"
        scene.rpnn.samples = 8
        scene.rpnn.sky_bake_width = 256
        bpy.context.view_layer.update()  # the camera's matrix_world
        camera = scene.camera
        corners = [list(camera.matrix_world @ v) for v in camera.data.view_frame(scene=scene)]
        report(status=attempt(write_still=True), corners=corners, origin=list(camera.matrix_world.translation),
               maps=sorted(p.name for p in (__import__("pathlib").Path({str(tmp_path)!r}) / "rpnn" / "Scene"
                                            / "export").glob("sky-*.exr")))
    """, tmp_path)
    assert result["status"][0] == ["FINISHED"], result
    assert len(result["maps"]) == 1
    image = read_exr(out)
    height, width = image.shape[:2]
    assert (height, width) == (24, 32)
    # Each pixel centre's camera ray: the view frame's corners are top right, bottom right, bottom left, top left.
    top_right, _, bottom_left, top_left = (np.array(c) for c in result["corners"])
    u = ((np.arange(width) + 0.5) / width)[None, :, None]
    v = ((np.arange(height) + 0.5) / height)[:, None, None]
    points = top_left + u * (top_right - top_left) + v * (bottom_left - top_left)
    directions = points - np.array(result["origin"])
    directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
    background = image[..., 3] < 1e-3
    assert 0.2 < background.mean() < 0.9
    # The background is the world the engine baked (256 x 128 map: 1.4 degrees a pixel), in the ray's direction:
    # a flipped or turned map shows in green (x spans +-0.35 across the frame) or red.
    np.testing.assert_allclose(image[background][:, :3], _gradient_sky(directions)[background], rtol=0.03)
    # No sun: the cloud is lit by the sky alone, and cannot be brighter than the sky's brightest radiance.
    cloud = image[image[..., 3] > 0.5][:, :3].mean(axis=0)
    assert (cloud > 0.05).all() and (cloud < [0.9, 0.9, 0.3]).all(), cloud


def test_an_animated_baked_world_is_baked_at_each_frame(tmp_path):
    fake = _fake_backend(tmp_path)
    result = run_blender(ENGINE + f"""
        scene, volume = path_traced_frames_scene({str(tmp_path)!r})
""" + GRADIENT_WORLD + """
        scene.rpnn.sky_bake_width = 64
        blue = combine.inputs["Blue"]
        for frame, value in ((1, 0.3), (2, 0.6)):
            blue.default_value = value
            blue.keyframe_insert("default_value", frame=frame)
        scene.frame_set(1)  # the UI's frame: the original world holds its values while frames 1..2 render
        scene.frame_start, scene.frame_end = 1, 2
        report(status=attempt(animation=True))
    """, tmp_path, env={"RPNN_BACKEND": str(fake)})
    assert result["status"][0] == ["FINISHED"], result
    maps = [json.loads(p.read_text())["sky"]["map"] for p in sorted((tmp_path / "scenes").glob("scene_*.json"))]
    assert len(maps) == 2 and maps[0] != maps[1]
    export = tmp_path / "rpnn" / "Scene" / "export"
    blues = [read_exr(export / name)[..., 2] for name in maps]
    np.testing.assert_allclose(blues[0], 0.3, rtol=1e-5)
    np.testing.assert_allclose(blues[1], 0.6, rtol=1e-5)  # frame 2's value, not the UI frame's
