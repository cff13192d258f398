"""The Blender extension, headless with the bpy wheel; every test runs Blender in its
own process with its own BLENDER_USER_RESOURCES (see blender_run.py)."""

import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest

from blender_run import REPO, run_blender
from rpnn.image_io import read_channel, read_exr

BL_EXT = next((Path(sys.executable).parents[1] / "lib").glob(
    "python3.11/site-packages/bpy/*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))


def _build_extension(out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, str(BL_EXT), "validate", str(REPO)], check=True, capture_output=True)
    subprocess.run([sys.executable, str(BL_EXT), "build", "--source-dir", str(REPO), "--output-dir", str(out)],
                   check=True, capture_output=True)
    return next(out.glob("*.zip"))


def test_manifest_validates_and_lists_every_addon_file():
    proc = subprocess.run([sys.executable, str(BL_EXT), "validate", str(REPO)], capture_output=True, text=True)
    assert proc.returncode == 0 and "Success" in proc.stdout, proc.stdout + proc.stderr
    manifest = tomllib.loads((REPO / "blender_manifest.toml").read_text())
    listed = set(manifest["build"]["paths"])
    files = {p.relative_to(REPO).as_posix() for p in (REPO / "rpnn_addon").rglob("*.py")}
    assert files <= listed, f"add to [build] paths: {sorted(files - listed)}"
    assert "__init__.py" in listed


def test_built_zip_installs_and_enables(tmp_path):
    zip_path = _build_extension(tmp_path / "dist")
    names = zipfile.ZipFile(zip_path).namelist()
    assert "blender_manifest.toml" in names and "rpnn_addon/operators.py" in names
    assert not any(n.startswith(("backend/", "tests/", "samples/")) for n in names)
    result = run_blender(f"""
        import addon_utils
        bpy.ops.extensions.package_install_files(filepath={str(zip_path)!r}, repo="user_default",
                                                 enable_on_install=True)
        module = "bl_ext.user_default.rpnn_clouds"
        prefs = bpy.context.preferences.addons[module].preferences
        check = bpy.ops.rpnn.check_backend()
        report(enabled=addon_utils.check(module)[1], has_render=hasattr(bpy.types, "RPNN_OT_render"),
               backend_pref=prefs.backend, check=sorted(check),
               panel=hasattr(bpy.types, "RPNN_PT_render") and hasattr(bpy.types, "RPNN_PT_viewport"))
    """, tmp_path)
    assert result == {"enabled": True, "has_render": True, "backend_pref": "rpnn", "check": ["FINISHED"],
                      "panel": True}


# Snippet preludes, indented like the test bodies below so they dedent together.
EXPORT = """
        import rpnn_addon
        from rpnn_addon.export import export_scene
        from scene_builders import *
        rpnn_addon.register()
"""


def test_export_known_scene_values(tmp_path):
    result = run_blender(EXPORT + f"""
        scene = empty_scene()
        vdb = cloud_vdb({str(tmp_path / 'c.vdb')!r}, n=8, voxel=0.25)
        obj = add_volume(scene, vdb, principled_material(color=(0.8, 0.6, 0.4), density=4.0, anisotropy=0.3),
                         location=(1, 2, 3), scale=(2, 2, 2))
        add_sun(scene, rotation_deg=(0, 0, 0), energy=2.0, color=(1.0, 0.5, 0.25), angle_deg=1.0, name="a")
        add_sun(scene, rotation_deg=(90, 0, 0), energy=1.0, name="b")
        add_sun(scene, rotation_deg=(0, 45, 0), energy=1.0, name="c")
        add_camera(scene, location=(0, -10, 1), resolution=(40, 30))
        scene.render.resolution_percentage = 50
        scene.camera.data.shift_x = 0.1
        scene.camera.data.sensor_fit = "VERTICAL"
        set_world(scene, color=(0.2, 0.4, 0.8), strength=0.5)
        result = export_scene(bpy.context, {str(tmp_path / 'export')!r}, "path_trace", 8, 3, 64)
        report(data=result.data, warnings=result.warnings)
    """, tmp_path)
    data = result["data"]
    volume = data["volumes"][0]
    suns = {round(s["irradiance"][0], 3): s for s in data["suns"]}
    # Sun a: no rotation -> travels along -Z; energy x colour; angle in radians.
    np.testing.assert_allclose(suns[2.0]["direction"], [0, 0, -1], atol=1e-6)
    np.testing.assert_allclose(suns[2.0]["irradiance"], [2.0, 1.0, 0.5], atol=1e-6)
    assert suns[2.0]["angle"] == pytest.approx(np.radians(1.0))
    directions = sorted(tuple(np.round(s["direction"], 5)) for s in data["suns"])
    # Sun b: rotated 90 deg about X -> -Z becomes +Y; sun c: 45 deg about Y -> (-sin, 0, -cos).
    assert (0.0, 1.0, 0.0) in [tuple(abs(v) if abs(v) < 1e-5 else v for v in d) for d in directions]
    assert any(np.allclose(d, [-np.sqrt(0.5), 0, -np.sqrt(0.5)], atol=1e-5) for d in directions)
    # Voxel (i,j,k) -> object (0.25 i, ...) -> world: scale 2, then location (1, 2, 3).
    np.testing.assert_allclose(volume["index_to_world"], [[0.5, 0, 0, 1], [0, 0.5, 0, 2], [0, 0, 0.5, 3],
                                                          [0, 0, 0, 1]], atol=1e-6)
    np.testing.assert_allclose(volume["object_to_world"], [[2, 0, 0, 1], [0, 2, 0, 2], [0, 0, 2, 3], [0, 0, 0, 1]],
                               atol=1e-6)
    assert volume["space"] == "object" and volume["grid"] == "density"
    # Principled Volume with black absorption colour: sigma_t = Density, albedo = Color.
    assert volume["density"] == pytest.approx(4.0)
    np.testing.assert_allclose(volume["albedo"], [0.8, 0.6, 0.4], atol=1e-6)
    assert volume["phase"] == {"type": "henyey_greenstein", "g": pytest.approx(0.3)}
    assert Path(volume["vdb"]) == tmp_path / "c.vdb"  # a file-backed volume is not copied
    camera = data["camera"]
    assert camera["resolution"] == [20, 15] and camera["sensor_fit"] == "vertical"
    assert camera["shift"] == [pytest.approx(0.1), 0.0]
    np.testing.assert_allclose(data["sky"]["radiance"], [0.1, 0.2, 0.4], atol=1e-6)
    assert data["render"] == {"method": "path_trace", "samples": 8, "seed": 3, "max_bounces": 64}
    assert result["warnings"] == []


def test_exported_density_semantics_reach_the_backend(tmp_path):
    # Object space on a 2x scaled object halves the extinction per world unit; world space keeps it.
    result = run_blender(EXPORT + f"""
        from rpnn.scene.build import build_render_scene
        from rpnn.scene.format import load_scene_file
        out = {{}}
        for space in ("OBJECT", "WORLD"):
            scene = empty_scene()
            obj = add_volume(scene, cloud_vdb({str(tmp_path / 'c.vdb')!r}, n=8), principled_material(density=6.0),
                             scale=(2, 2, 2))
            obj.data.render.space = space
            add_camera(scene)
            result = export_scene(bpy.context, {str(tmp_path)!r} + "/export_" + space, "path_trace", 1, 0, 8)
            out[space] = build_render_scene(load_scene_file(result.scene_path)).media[0].extinction
        report(**out)
    """, tmp_path)
    assert result["OBJECT"] == pytest.approx(3.0)
    assert result["WORLD"] == pytest.approx(6.0)


def test_procedural_volume_is_exported_through_evaluated_grids(tmp_path):
    result = run_blender(EXPORT + f"""
        from rpnn.volume.vdb import read_float_grid
        scene = empty_scene()
        bpy.ops.mesh.primitive_ico_sphere_add(radius=1.0)
        sphere = bpy.context.active_object
        data = bpy.data.volumes.new("fog")
        obj = bpy.data.objects.new("fog", data)
        scene.collection.objects.link(obj)
        modifier = obj.modifiers.new("to volume", "MESH_TO_VOLUME")
        modifier.object = sphere
        modifier.density = 1.0
        modifier.resolution_mode = "VOXEL_SIZE"
        modifier.voxel_size = 0.1
        data.materials.append(principled_material())
        sphere.hide_render = True
        sphere.hide_set(True)
        add_camera(scene)
        result = export_scene(bpy.context, {str(tmp_path / 'export')!r}, "path_trace", 1, 0, 8)
        grid = read_float_grid(result.data["volumes"][0]["vdb"], "density")
        report(vdb=result.data["volumes"][0]["vdb"], active=int((grid.values > 0).sum()),
               shape=list(grid.values.shape), warnings=result.warnings)
    """, tmp_path)
    assert Path(result["vdb"]).parent == tmp_path / "export"
    assert result["active"] > 1000 and min(result["shape"]) >= 15


def test_unsupported_content_warns(tmp_path):
    result = run_blender(EXPORT + f"""
        scene, volume = basic_scene({str(tmp_path)!r})
        point = bpy.data.objects.new("bulb", bpy.data.lights.new("bulb", "POINT"))
        scene.collection.objects.link(point)
        bpy.ops.mesh.primitive_cube_add()
        result = export_scene(bpy.context, {str(tmp_path / 'export')!r}, "path_trace", 1, 0, 8)
        report(warnings=result.warnings)
    """, tmp_path)
    text = "\n".join(result["warnings"])
    assert "bulb (point)" in text and "Cube" in text


RENDER = EXPORT + """
        def attempt(**kwargs):
            try:
                return sorted(bpy.ops.rpnn.render(**kwargs)), ""
            except RuntimeError as exc:
                return ["ERROR"], str(exc)
"""


def test_operator_renders_into_the_compositor(tmp_path):
    out = tmp_path / "render.exr"
    result = run_blender(RENDER + f"""
        scene, volume = basic_scene({str(tmp_path)!r})
        mine = bpy.data.node_groups.new("my comp", "CompositorNodeTree")
        scene.compositing_node_group = mine
        status, message = attempt(method="PATH_TRACE", samples=4, filepath={str(out)!r})
        group = scene.compositing_node_group
        image = group.nodes["Image"].image if group is not None and "Image" in group.nodes else None
        previous = scene.rpnn.previous_compositor.name if scene.rpnn.previous_compositor else None
        # Composite with a fast engine: the output must be the EXR, pixel for pixel.
        scene.render.engine = "BLENDER_WORKBENCH"
        scene.render.image_settings.file_format = "OPEN_EXR"
        scene.render.image_settings.color_depth = "32"
        scene.view_settings.view_transform = "Standard"
        scene.render.filepath = {str(tmp_path / 'composited.exr')!r}
        bpy.ops.render.render(write_still=True)
        bpy.ops.rpnn.restore_compositor()
        report(status=status, message=message, group=group.name, image=image.name if image else None,
               image_size=list(image.size) if image else None, previous=previous,
               restored=scene.compositing_node_group.name)
    """, tmp_path)
    assert result["status"] == ["FINISHED"], result["message"]
    assert result["group"] == "RPNN Result" and result["image"] == "RPNN Path Trace"
    assert result["image_size"] == [24, 16] and result["previous"] == "my comp" and result["restored"] == "my comp"
    rendered = read_exr(out)
    composited = read_exr(tmp_path / "composited.exr")
    assert rendered[..., 3].max() > 0.5
    np.testing.assert_allclose(composited, rendered, atol=1e-6)


def test_rpnn_method_renders_through_the_operator(tmp_path):
    out = tmp_path / "rpnn.exr"
    auto_out = tmp_path / "rpnn-auto.exr"
    bounce_out = tmp_path / "rpnn-bounce.exr"
    result = run_blender(RENDER + f"""
        scene, volume = basic_scene({str(tmp_path)!r})
        node = volume.active_material.node_tree.nodes["Principled Volume"]
        node.inputs["Anisotropy"].default_value = 0.857  # the shipped model's phase function
        node.inputs["Color"].default_value = (0.99, 0.99, 0.99, 1.0)
        node.inputs["Density"].default_value = 30.0
        scene.world = None
        status, message = attempt(method="RPNN", samples=2, filepath={str(out)!r})
        group = scene.compositing_node_group
        image = group.nodes["Image"].image if group else None
        facts = dict(image=image and image.name, type=image and image.type, size=image and list(image.size),
                     channels=image and image.channels)
        scene.rpnn.explicit_bounces = 0  # ignored while Auto is on (this cloud's model is the general one: auto is 1)
        auto = attempt(method="RPNN", samples=2, filepath={str(auto_out)!r})
        scene.rpnn.explicit_bounces_auto = False
        bounce = attempt(method="RPNN", samples=2, filepath={str(bounce_out)!r})
        report(status=status, message=message, auto=auto, bounce=bounce, **facts)
    """, tmp_path)
    assert result["status"] == ["FINISHED"], result["message"]
    assert result["auto"][0] == ["FINISHED"] and result["bounce"][0] == ["FINISHED"], result
    image = read_exr(out)
    # Auto (the default) decides while it is on; off, the count reaches the backend: same
    # seed, another estimator (with its own path-traced samples per pixel), another image
    # of the same cloud.
    np.testing.assert_array_equal(read_exr(auto_out), image)
    bounced = read_exr(bounce_out)
    assert abs(bounced[..., 3].mean() - image[..., 3].mean()) < 0.03
    assert np.corrcoef(bounced[..., 3].ravel(), image[..., 3].ravel())[0, 1] > 0.9
    assert np.abs(bounced[..., :3] - image[..., :3]).max() > 1e-3
    # The EXR's extra 'fallback' channel must not turn it into a multilayer image for Blender.
    assert result["image"] == "RPNN Render" and result["type"] == "IMAGE" and result["channels"] == 4
    assert result["size"] == [image.shape[1], image.shape[0]]
    assert read_channel(out, "fallback").shape == image.shape[:2]
    assert np.isfinite(image).all() and image[..., 3].max() > 0.5 and image[..., :3].max() > 0.05


def test_rpnn_method_outside_the_model_domain_fails_with_the_backends_message(tmp_path):
    result = run_blender(RENDER + f"""
        scene, volume = basic_scene({str(tmp_path)!r})
        node = volume.active_material.node_tree.nodes["Principled Volume"]
        node.inputs["Anisotropy"].default_value = 0.97  # beyond every shipped model's g
        report(result=attempt(method="RPNN", samples=1, filepath={str(tmp_path / 'x.exr')!r}))
    """, tmp_path)
    status, message = result["result"]
    assert status == ["ERROR"] and "trained for Henyey-Greenstein" in message
    assert not (tmp_path / "x.exr").exists()


@pytest.mark.parametrize("case, expected", [
    ("no_camera", "no camera"),
    ("no_volume", "no visible volume"),
    ("missing_grid", "has no grid named 'heat'"),
    ("unwritable", "does not exist"),
    ("output_is_folder", "is a folder"),
    ("backend_missing", "was not found"),
])
def test_bad_scenes_give_clear_errors(tmp_path, case, expected):
    env = {"RPNN_BACKEND": str(tmp_path / "no-such-rpnn")} if case == "backend_missing" else None
    result = run_blender(RENDER + f"""
        scene, volume = basic_scene({str(tmp_path)!r})
        case = {case!r}
        target = {str(tmp_path / 'out.exr')!r}
        if case == "no_camera":
            scene.camera = None
        elif case == "no_volume":
            volume.hide_render = True
        elif case == "missing_grid":
            node = volume.active_material.node_tree.nodes["Principled Volume"]
            node.inputs["Density Attribute"].default_value = "heat"
        elif case == "unwritable":
            target = {str(tmp_path / 'missing' / 'out.exr')!r}
        elif case == "output_is_folder":
            target = {str(tmp_path)!r}
        status, message = attempt(method="PATH_TRACE", samples=1, filepath=target)
        report(status=status, message=message, blender_alive=bpy.context.scene is not None)
    """, tmp_path, env=env)
    assert result["status"] == ["ERROR"] and expected in result["message"], result
    assert "Traceback" not in result["message"]
    assert result["blender_alive"]


def test_sky_only_scene_renders(tmp_path):
    out = tmp_path / "sky.exr"
    result = run_blender(RENDER + f"""
        scene, volume = basic_scene({str(tmp_path)!r})
        for obj in list(scene.objects):
            if obj.type == "LIGHT":
                bpy.data.objects.remove(obj)
        report(result=attempt(method="PATH_TRACE", samples=2, filepath={str(out)!r}))
    """, tmp_path)
    assert result["result"][0] == ["FINISHED"], result
    image = read_exr(out)
    assert np.isfinite(image).all() and image[..., :3].mean() > 0.05


def test_backend_crash_mid_render_keeps_previous_output(tmp_path):
    fake = tmp_path / "crashing-rpnn"
    fake.write_text(f"#!{sys.executable}\n" + """
import json, os, signal, sys
if "--version" in sys.argv:
    print("rpnn 0.0-fake"); sys.exit(0)
print(json.dumps({"progress": 0.3, "stage": "path tracing"}), file=sys.stderr, flush=True)
print("Segmentation fault in the fake backend", file=sys.stderr, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
""")
    fake.chmod(0o755)
    out = tmp_path / "keep.exr"
    out.write_bytes(b"earlier good render")
    result = run_blender(RENDER + f"""
        scene, volume = basic_scene({str(tmp_path)!r})
        status, message = attempt(method="PATH_TRACE", samples=1, filepath={str(out)!r})
        report(status=status, message=message, images=[i.name for i in bpy.data.images])
    """, tmp_path, env={"RPNN_BACKEND": str(fake)})
    assert result["status"] == ["ERROR"]
    assert "killed by signal 9" in result["message"] and "Segmentation fault" in result["message"]
    assert out.read_bytes() == b"earlier good render"
    assert not any(name.startswith("RPNN") for name in result["images"])


def test_exported_scene_agrees_with_cycles(tmp_path):
    # Our path tracer on the exported scene file vs Cycles on the Blender scene itself.
    result = run_blender(RENDER + f"""
        scene, volume = basic_scene({str(tmp_path)!r}, resolution=(32, 24))
        scene.rpnn.max_bounces = 32
        for seed in (1, 2):
            scene.rpnn.seed = seed
            scene.cycles.seed = seed
            attempt(method="PATH_TRACE", samples=128, filepath={str(tmp_path)!r} + f"/ours{{seed}}.exr")
            bpy.ops.rpnn.render_cycles_reference(samples=128, filepath={str(tmp_path)!r} + f"/cycles{{seed}}.exr")
        report(done=True)
    """, tmp_path, timeout=600)
    assert result["done"]
    ours = [read_exr(tmp_path / f"ours{s}.exr")[..., :3] for s in (1, 2)]
    cycles = [read_exr(tmp_path / f"cycles{s}.exr")[..., :3] for s in (1, 2)]
    assert np.mean(ours) == pytest.approx(np.mean(cycles), rel=0.03)
    cross = np.mean([(o - c) ** 2 for o in ours for c in cycles])
    noise = 0.5 * (np.mean((ours[0] - ours[1]) ** 2) + np.mean((cycles[0] - cycles[1]) ** 2))
    assert cross <= 1.25 * noise, (cross, noise)
    assert (read_exr(tmp_path / "ours1.exr")[..., 3] > 0.5).mean() > 0.1


def test_vdb_sequence_exports_the_current_frame(tmp_path):
    result = run_blender(EXPORT + f"""
        scene = empty_scene()
        for frame, n in ((1, 8), (2, 12), (3, 6)):
            cloud_vdb({str(tmp_path)!r} + f"/seq_{{frame:04d}}.vdb", n=n)
        obj = add_volume(scene, {str(tmp_path / 'seq_0001.vdb')!r})
        obj.data.is_sequence = True
        obj.data.frame_duration = 3
        add_camera(scene)
        scene.frame_set(2)
        result = export_scene(bpy.context, {str(tmp_path / 'export')!r}, "path_trace", 1, 0, 8)
        report(vdb=result.data["volumes"][0]["vdb"])
    """, tmp_path)
    assert Path(result["vdb"]).name == "seq_0002.vdb"


def test_volume_scatter_mie_with_absorption_exports_cycles_coefficients(tmp_path):
    result = run_blender(EXPORT + f"""
        scene = empty_scene()
        material = scatter_material("mie", phase="MIE", diameter=12.0)
        add_volume(scene, cloud_vdb({str(tmp_path / 'c.vdb')!r}), material)
        add_camera(scene)
        add_sun(scene)
        result = export_scene(bpy.context, {str(tmp_path / 'export')!r}, "path_trace", 1, 0, 8)
        report(volume=result.data["volumes"][0], warnings=result.warnings)
    """, tmp_path)
    volume = result["volume"]
    # sigma_s = 0.9 x 5, sigma_a = (1 - 0.9) x 5: sigma_t = 5, albedo 0.9.
    assert volume["density"] == pytest.approx(5.0)
    np.testing.assert_allclose(volume["albedo"], [0.9] * 3, atol=1e-6)
    assert volume["phase"] == {"type": "mie", "diameter_um": pytest.approx(12.0)}
    assert result["warnings"] == []


def test_compare_operator_shows_metrics_and_difference(tmp_path):
    result = run_blender(RENDER + f"""
        scene, volume = basic_scene({str(tmp_path)!r})
        scene.rpnn.output_dir = {str(tmp_path)!r}
        attempt(method="PATH_TRACE", samples=8)
        bpy.ops.rpnn.render_cycles_reference(samples=8)
        status = sorted(bpy.ops.rpnn.compare())
        s = scene.rpnn
        report(status=status, valid=s.metrics_valid, relmse=s.relmse, flip=s.flip, ratio=s.mean_ratio,
               images=sorted(i.name for i in bpy.data.images), render=s.last_render)
    """, tmp_path)
    assert result["status"] == ["FINISHED"] and result["valid"]
    assert 0.0 < result["relmse"] < 1.0 and 0.0 < result["flip"] < 0.5
    assert 0.8 < result["ratio"] < 1.2
    assert "RPNN Difference" in result["images"]
    assert Path(result["render"]).with_name("render_path_trace_difference.exr").is_file()


def test_headless_script_with_the_bpy_wheel(tmp_path):
    blend = tmp_path / "scene.blend"
    run_blender(EXPORT + f"""
        scene, volume = basic_scene({str(tmp_path)!r})
        node = volume.active_material.node_tree.nodes["Principled Volume"]
        node.inputs["Anisotropy"].default_value = 0.97  # beyond every shipped model's g: RPNN refused
        bpy.ops.wm.save_as_mainfile(filepath={str(blend)!r})
        report(saved=True)
    """, tmp_path)
    env = {**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "res"),
           "RPNN_BACKEND": str(Path(sys.executable).with_name("rpnn"))}
    out = tmp_path / "headless.exr"
    proc = subprocess.run([sys.executable, str(REPO / "samples" / "render_rpnn.py"), "--blend", str(blend),
                           "--method", "path_trace", "--samples", "2", "--output", str(out),
                           "--preview", str(tmp_path / "headless.png")], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert read_exr(out).shape == (16, 24, 4) and (tmp_path / "headless.png").stat().st_size > 0
    failing = subprocess.run([sys.executable, str(REPO / "samples" / "render_rpnn.py"), "--blend", str(blend),
                              "--method", "rpnn", "--output", str(tmp_path / "rpnn.exr")],
                             capture_output=True, text=True, env=env)
    assert failing.returncode == 1 and "trained for Henyey-Greenstein" in failing.stderr
    bad = subprocess.run([sys.executable, str(REPO / "samples" / "render_rpnn.py"), "--blend", str(blend),
                          "--explicit-bounces", "two", "--output", str(tmp_path / "bad.exr")],
                         capture_output=True, text=True, env=env)
    assert bad.returncode == 1 and "use auto or a count" in bad.stderr and not (tmp_path / "bad.exr").exists()
