"""The add-on writes through the scene format module (rpnn_addon/scene_schema.py, a link
to rpnn/scene/schema.py): every feature exported from Blender gives a valid file, and
the extension zip carries the module's real content."""

import zipfile
from pathlib import Path

import numpy as np
import pytest

from blender_run import REPO, run_blender
from rpnn.scene import schema
from rpnn.scene.format import load_scene_file
from test_addon import EXPORT, _build_extension


def test_every_feature_exports_to_a_valid_scene_file(tmp_path):
    result = run_blender(EXPORT + f"""
        from rpnn_addon import scene_schema
        scene = empty_scene()
        tmp = {str(tmp_path)!r}
        principled = add_volume(scene, cloud_vdb(tmp + "/a.vdb", n=8, voxel=0.25),
                                principled_material(color=(0.8, 0.6, 0.4), density=4.0, anisotropy=0.3),
                                location=(1, 2, 3), scale=(2, 2, 2), name="principled")
        for frame, n in ((1, 8), (2, 12), (3, 6)):
            cloud_vdb(tmp + f"/seq_{{frame:04d}}.vdb", n=n)
        sequence = add_volume(scene, tmp + "/seq_0001.vdb", principled_material(anisotropy=1.0),
                              location=(-3, 0, 0), name="sequence")
        sequence.data.is_sequence = True
        sequence.data.frame_duration = 3
        sequence.data.render.space = "WORLD"
        add_volume(scene, cloud_vdb(tmp + "/c.vdb", n=8), scatter_material("hg", anisotropy=-0.4, density=3.0),
                   location=(0, 3, 0), name="scatter_hg")
        add_volume(scene, cloud_vdb(tmp + "/d.vdb", n=8), scatter_material("mie", "MIE", diameter=12.0),
                   location=(0, -3, 0), name="scatter_mie")
        add_sun(scene, rotation_deg=(0, 0, 0), energy=2.0, color=(1.0, 0.5, 0.25), angle_deg=1.0, name="sun_a")
        add_sun(scene, rotation_deg=(30, 0, 60), energy=1.0, angle_deg=0.0, name="sun_b")
        camera = add_camera(scene, location=(0, -12, 1), resolution=(40, 30))
        camera.data.shift_x, camera.data.shift_y = 0.1, -0.05
        camera.data.sensor_fit = "VERTICAL"
        scene.render.pixel_aspect_x = 2.0
        set_world(scene, color=(0.2, 0.4, 0.8), strength=0.5)
        scene.frame_set(2)
        files = {{}}
        for projection in ("PERSP", "ORTHO"):
            camera.data.type = projection
            camera.data.ortho_scale = 9.0
            result = export_scene(bpy.context, tmp + "/export_" + projection, "rpnn", 4, 7, 12)
            read = scene_schema.read_scene(result.scene_path)  # the module, as the add-on ships it
            files[projection] = {{"path": str(result.scene_path), "data": result.data, "warnings": result.warnings,
                                 "read_back": scene_schema.to_dict(read) == result.data}}
        report(**files)
    """, tmp_path)
    persp, ortho = result["PERSP"], result["ORTHO"]
    assert persp["read_back"] and ortho["read_back"]
    assert persp["warnings"] == [] and ortho["warnings"] == []
    data = persp["data"]
    volumes = {v["name"]: v for v in data["volumes"]}
    assert sorted(volumes) == ["principled", "scatter_hg", "scatter_mie", "sequence"]
    assert volumes["principled"]["space"] == "object" and volumes["sequence"]["space"] == "world"
    assert Path(volumes["sequence"]["vdb"]).name == "seq_0002.vdb"
    # Blender's Anisotropy of 1 is exported as Cycles uses it, clamped to 0.999 (the format's range).
    assert volumes["sequence"]["phase"] == {"type": "henyey_greenstein", "g": pytest.approx(0.999)}
    assert volumes["scatter_hg"]["phase"] == {"type": "henyey_greenstein", "g": pytest.approx(-0.4)}
    assert volumes["scatter_mie"]["phase"] == {"type": "mie", "diameter_um": pytest.approx(12.0)}
    np.testing.assert_allclose(volumes["scatter_hg"]["albedo"], [0.9] * 3, atol=1e-6)
    assert volumes["scatter_hg"]["density"] == pytest.approx(3.0)
    np.testing.assert_allclose(volumes["principled"]["object_to_world"],
                               [[2, 0, 0, 1], [0, 2, 0, 2], [0, 0, 2, 3], [0, 0, 0, 1]], atol=1e-6)
    assert sorted(s["angle"] for s in data["suns"]) == [0.0, pytest.approx(np.radians(1.0))]
    np.testing.assert_allclose(data["sky"]["radiance"], [0.1, 0.2, 0.4], atol=1e-6)
    camera = data["camera"]
    assert camera["projection"] == "perspective" and ortho["data"]["camera"]["projection"] == "orthographic"
    assert ortho["data"]["camera"]["ortho_scale"] == pytest.approx(9.0)
    assert camera["shift"] == [pytest.approx(0.1), pytest.approx(-0.05)] and camera["sensor_fit"] == "vertical"
    assert camera["pixel_aspect"] == [2.0, 1.0] and camera["resolution"] == [40, 30]
    assert data["render"] == {"method": "rpnn", "samples": 4, "seed": 7, "max_bounces": 12}
    # The same files through this interpreter's module and the backend's reader.
    for exported in (persp, ortho):
        text = Path(exported["path"]).read_text()
        assert schema.to_dict(schema.parse_scene(schema.loads(text))) == exported["data"]
        scene_file = load_scene_file(Path(exported["path"]))
        assert [v.name for v in scene_file.volumes] == [v["name"] for v in exported["data"]["volumes"]]


def test_export_refuses_a_scene_the_format_cannot_hold(tmp_path):
    result = run_blender(EXPORT + f"""
        from rpnn_addon.export import ExportError
        scene = empty_scene()
        add_volume(scene, cloud_vdb({str(tmp_path / 'c.vdb')!r}, n=8))
        add_sun(scene, energy=-2.0)  # Blender allows a negative strength
        add_camera(scene)
        try:
            export_scene(bpy.context, {str(tmp_path / 'export')!r}, "path_trace", 1, 0, 8)
            report(error=None)
        except ExportError as exc:
            report(error=str(exc))
    """, tmp_path)
    assert "'suns[0].irradiance[0]' is -2.0, it must be >= 0" in result["error"], result["error"]
    assert not (tmp_path / "export" / "scene.json").exists()


def test_extension_zip_carries_the_format_module_and_the_installed_addon_uses_it(tmp_path):
    zip_path = _build_extension(tmp_path / "dist")
    shipped = zipfile.ZipFile(zip_path).read("rpnn_addon/scene_schema.py")
    assert shipped == (REPO / "backend" / "rpnn" / "scene" / "schema.py").read_bytes()
    result = run_blender(f"""
        bpy.ops.extensions.package_install_files(filepath={str(zip_path)!r}, repo="user_default",
                                                 enable_on_install=True)
        import importlib
        module = importlib.import_module("bl_ext.user_default.rpnn_clouds.rpnn_addon.scene_schema")
        report(file=module.__file__, version=module.FORMAT_VERSION, default=module.DEFAULT_MAX_BOUNCES,
               property_default=bpy.types.Scene.bl_rna.properties["rpnn"].fixed_type.properties["max_bounces"].default,
               scene_default=bpy.context.scene.rpnn.max_bounces)
    """, tmp_path)
    # The installed copy (under this test's Blender user resources), a real file.
    assert Path(result["file"]).is_relative_to(tmp_path) and not Path(result["file"]).is_symlink()
    assert result["version"] == schema.FORMAT_VERSION
    assert result["default"] == result["property_default"] == result["scene_default"] == schema.DEFAULT_MAX_BOUNCES
