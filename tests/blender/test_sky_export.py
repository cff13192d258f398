"""The World's export (rpnn_addon/export/world.py): a constant colour as a uniform sky,
every other world baked by Cycles into an equirectangular map in the Environment
Texture's convention, cached per world, with the Sky Texture's sun disc in the map."""

import numpy as np

from blender_run import run_blender
from rpnn.image_io import read_exr, write_exr
from test_addon import EXPORT

WIDTH = 32


def _pattern(width=WIDTH):
    """An asymmetric map: every pixel different, so any flip or shift shows."""
    height = width // 2
    rows, columns = np.mgrid[0:height, 0:width]
    return np.stack([0.1 + columns / width, 0.2 + rows / height, 0.3 + ((rows * 7 + columns * 3) % 11) / 11.0], -1)


def test_an_environment_texture_bakes_to_itself_and_is_cached(tmp_path):
    # Baking an Environment Texture (Closest) at the map's own resolution must give the map
    # back pixel for pixel: the bake's camera and Cycles' texture lookup share the convention.
    source = _pattern()
    write_exr(tmp_path / "source.exr", np.concatenate([source, np.ones(source.shape[:2] + (1,))], -1))
    result = run_blender(EXPORT + f"""
        import os, time
        from rpnn_addon.export.world import export_world
        world = bpy.data.worlds.new("hdri")
        world.use_nodes = True
        tree = world.node_tree
        texture = tree.nodes.new("ShaderNodeTexEnvironment")
        texture.image = bpy.data.images.load({str(tmp_path / 'source.exr')!r})
        texture.image.colorspace_settings.name = "Non-Color"
        texture.interpolation = "Closest"
        tree.links.new(texture.outputs["Color"], tree.nodes["Background"].inputs["Color"])
        tree.nodes["Background"].inputs["Strength"].default_value = 2.0
        folder = {str(tmp_path / 'export')!r}
        os.makedirs(folder)
        warnings = []
        first = export_world(world, folder, warnings, {WIDTH})
        stamp = os.stat(os.path.join(folder, first.map)).st_mtime_ns
        again = export_world(world, folder, warnings, {WIDTH})
        cached = os.stat(os.path.join(folder, again.map)).st_mtime_ns == stamp
        tree.nodes["Background"].inputs["Strength"].default_value = 3.0
        changed = export_world(world, folder, warnings, {WIDTH})
        report(map=first.map, again=again.map, cached=cached, changed=changed.map, warnings=warnings,
               strength=first.strength, scenes=len(bpy.data.scenes), files=sorted(os.listdir(folder)))
    """, tmp_path)
    assert result["map"] == result["again"] and result["cached"]
    assert result["changed"] != result["map"]  # a changed world bakes anew
    assert result["warnings"] == [] and result["strength"] == 1.0
    assert result["scenes"] == 1  # the bake's scene is gone
    assert sorted(result["files"]) == sorted([result["map"], result["changed"]])  # no temporary left
    baked = read_exr(tmp_path / "export" / result["map"])[..., :3]
    np.testing.assert_allclose(baked[1:-1], 2.0 * source[1:-1], rtol=1e-5, atol=1e-6)
    # At the poles float32 camera rays land on neighbouring columns now and then.
    np.testing.assert_allclose(baked[[0, -1]].mean(axis=1), 2.0 * source[[0, -1]].mean(axis=1), rtol=0.05)


def test_every_sky_texture_type_bakes_with_its_sun_disc_in_the_map(tmp_path):
    result = run_blender(EXPORT + f"""
        import os, math
        from rpnn_addon.export.world import export_world
        types = bpy.types.ShaderNodeTexSky.bl_rna.properties["sky_type"].enum_items.keys()
        folder = {str(tmp_path / 'export')!r}
        os.makedirs(folder)
        out = {{}}
        for sky_type in types:
            world = bpy.data.worlds.new(sky_type)
            world.use_nodes = True
            tree = world.node_tree
            sky = tree.nodes.new("ShaderNodeTexSky")
            sky.sky_type = sky_type
            if hasattr(sky, "sun_disc"):
                sky.sun_disc = True
            sky.sun_elevation = math.radians(30.0)
            sky.sun_size = math.radians(4.0)
            tree.links.new(sky.outputs["Color"], tree.nodes["Background"].inputs["Color"])
            warnings = []
            out[sky_type] = [export_world(world, folder, warnings, 64).map, warnings]
        report(types=types, out=out)
    """, tmp_path)
    # Blender 5.0 offers these four; each one bakes.
    assert sorted(result["types"]) == ["HOSEK_WILKIE", "MULTIPLE_SCATTERING", "PREETHAM", "SINGLE_SCATTERING"]
    for sky_type, (name, warnings) in result["out"].items():
        assert warnings == []
        pixels = read_exr(tmp_path / "export" / name)[..., :3].astype(np.float64)
        assert np.isfinite(pixels).all() and pixels.min() >= 0.0
        height = pixels.shape[0]
        assert pixels[: height // 2].mean() > 0.0, sky_type  # the sky is lit
        if sky_type in ("SINGLE_SCATTERING", "MULTIPLE_SCATTERING"):
            # The sun disc is in the map: its brightest pixel sits at the sun's elevation of 30 degrees.
            row, _ = np.unravel_index(np.argmax(pixels.sum(-1)), pixels.shape[:2])
            elevation = 90.0 - (row + 0.5) / height * 180.0
            assert abs(elevation - 30.0) <= 180.0 / height + 1e-9, (sky_type, elevation)


def test_worlds_that_cannot_be_exported_are_named(tmp_path):
    result = run_blender(EXPORT + f"""
        import os
        from rpnn_addon.export.world import export_world
        folder = {str(tmp_path / 'export')!r}
        os.makedirs(folder)
        world = bpy.data.worlds.new("foggy")
        world.use_nodes = True
        tree = world.node_tree
        fog = tree.nodes.new("ShaderNodeVolumePrincipled")
        tree.links.new(fog.outputs[0], tree.nodes["World Output"].inputs["Volume"])
        path = tree.nodes.new("ShaderNodeLightPath")
        tree.links.new(path.outputs["Is Camera Ray"], tree.nodes["Background"].inputs["Strength"])
        warnings = []
        sky = export_world(world, folder, warnings, 16)
        plain = bpy.data.worlds.new("plain")
        plain.use_nodes = True
        plain.node_tree.nodes["Background"].inputs["Color"].default_value = (0.2, 0.4, 0.8, 1.0)
        plain.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.5
        uniform = export_world(plain, folder, [], 16)
        report(warnings=warnings, map=sky.map, radiance=list(uniform.radiance), uniform_map=uniform.map)
    """, tmp_path)
    assert any("'foggy'" in w and "world volume" in w for w in result["warnings"])
    assert any("'foggy'" in w and "Light Path" in w for w in result["warnings"])
    assert result["map"]  # the surface is still baked
    np.testing.assert_allclose(result["radiance"], [0.1, 0.2, 0.4], rtol=1e-6)
    assert result["uniform_map"] == ""  # a constant colour stays a uniform sky, exactly


def test_an_exported_sky_texture_world_reads_back_in_the_backend(tmp_path):
    from rpnn.scene.build import build_render_scene
    from rpnn.scene.format import load_scene_file

    result = run_blender(EXPORT + f"""
        scene, _ = basic_scene({str(tmp_path)!r})
        tree = scene.world.node_tree
        sky = tree.nodes.new("ShaderNodeTexSky")
        sky.sky_type = "MULTIPLE_SCATTERING"
        tree.links.new(sky.outputs["Color"], tree.nodes["Background"].inputs["Color"])
        result = export_scene(bpy.context, {str(tmp_path / 'export')!r}, "path_trace", 4, 0, 8, sky_bake_width=32)
        report(path=str(result.scene_path), sky=result.data["sky"], version=result.data["version"],
               warnings=result.warnings)
    """, tmp_path)
    assert result["warnings"] == [] and result["version"] == 2
    assert result["sky"]["map"].startswith("sky-") and result["sky"]["radiance"] == [0.0, 0.0, 0.0]
    scene = build_render_scene(load_scene_file(result["path"]))
    assert scene.environment.pixels.shape == (16, 32, 3) and scene.environment.pixels.max() > 0.0


def test_the_sky_bake_width_setting_reaches_the_bake_and_is_cached_per_width(tmp_path):
    # Through backend_job, the export of both the Render operator and the F12 engine.
    result = run_blender(EXPORT + f"""
        import json, os
        from pathlib import Path
        from rpnn_addon import engine
        from rpnn_addon.export import world as world_export
        from rpnn_addon.export.world import DEFAULT_BAKE_WIDTH
        scene, _ = basic_scene({str(tmp_path)!r})
        scene.rpnn.output_dir = {str(tmp_path / 'work')!r}
        tree = scene.world.node_tree
        sky = tree.nodes.new("ShaderNodeTexSky")
        sky.sky_type = "MULTIPLE_SCATTERING"
        tree.links.new(sky.outputs["Color"], tree.nodes["Background"].inputs["Color"])
        settings = scene.rpnn
        default = settings.sky_bake_width
        rounded = {{}}
        for asked in (101, 10, 100000):
            settings.sky_bake_width = asked
            rounded[asked] = settings.sky_bake_width
        bakes = []
        bake = world_export.bake_world
        world_export.bake_world = lambda world, path, width: (bakes.append(width), bake(world, path, width))
        maps = []
        for width in (64, 128, 64):
            settings.sky_bake_width = width
            job = engine.backend_job(bpy.context, bpy.context.evaluated_depsgraph_get(), "PATH_TRACE", 1,
                                     Path({str(tmp_path / 'out.exr')!r}))
            maps.append(json.loads(open(job.arguments[0]).read())["sky"]["map"])
        folder = os.path.dirname(job.arguments[0])
        report(default=default, default_constant=DEFAULT_BAKE_WIDTH, rounded=rounded, bakes=bakes, maps=maps,
               folder=folder, files=sorted(f for f in os.listdir(folder) if f.startswith(("sky-", ".sky-"))))
    """, tmp_path)
    assert result["default"] == result["default_constant"] == 1024
    # Even widths within the bounds: the map is width x width / 2.
    assert result["rounded"] == {"101": 102, "10": 64, "100000": 8192}
    first, second, again = result["maps"]
    assert first != second and again == first  # one file per width; the first width's file is used again
    assert result["bakes"] == [64, 128]  # ... without baking it again
    assert result["files"] == sorted([first, second])
    for name, width in ((first, 64), (second, 128)):
        pixels = read_exr(tmp_path / result["folder"] / name)
        assert pixels.shape[:2] == (width // 2, width) and pixels[..., :3].max() > 0.0


def test_the_cache_key_reads_nested_settings_by_value_for_original_and_evaluated_worlds(tmp_path):
    result = run_blender(EXPORT + f"""
        from rpnn_addon.export import world as world_export
        scene, _ = basic_scene({str(tmp_path)!r})
        tree = scene.world.node_tree
        tree.nodes.new("ShaderNodeTexEnvironment")  # its image user is a nested struct
        ramp = tree.nodes.new("ShaderNodeValToRGB")
        tree.links.new(ramp.outputs["Color"], tree.nodes["Background"].inputs["Color"])
        evaluated = scene.world.evaluated_get(bpy.context.evaluated_depsgraph_get())
        lines = []
        world_export._tree_text(evaluated.node_tree, lines, set())
        hashes = [world_export.world_hash(scene.world, 64), world_export.world_hash(evaluated, 64)]
        ramp.color_ramp.elements[1].color = (0.2, 0.4, 0.8, 1.0)
        hashes.append(world_export.world_hash(scene.world, 64))
        report(hashes=hashes, addresses=[line for line in lines if "0x" in line])
    """, tmp_path)
    original, evaluated, changed_ramp = result["hashes"]
    # The engine hashes the evaluated world: the same key as the original, with no memory address in it
    # (an address would miss the cache on every frame and in every session).
    assert evaluated == original and result["addresses"] == []
    assert changed_ramp != original  # a changed colour ramp stop bakes anew
