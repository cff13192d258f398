"""Showing a result in the compositor leaves the scene's render settings alone."""

import numpy as np

from blender_run import run_blender
from rpnn.image_io import read_exr, write_exr

COLOUR = [0.25, 0.5, 0.75, 1.0]


def test_an_image_of_another_size_is_fitted_and_the_render_resolution_kept(tmp_path):
    exr = tmp_path / "result.exr"
    write_exr(exr, np.tile(np.float32(COLOUR), (16, 24, 1)))  # rendered at 24x16
    result = run_blender(f"""
        import rpnn_addon
        from rpnn_addon.compositor import load_image, show_in_compositor
        from scene_builders import add_camera, empty_scene
        rpnn_addon.register()
        scene = empty_scene()
        add_camera(scene, resolution=(40, 30))  # the resolution changed since
        scene.render.resolution_percentage = 50
        notes = show_in_compositor(scene, load_image({str(exr)!r}, "RPNN Path Trace"))
        render = scene.render
        resolution = [render.resolution_x, render.resolution_y, render.resolution_percentage]
        render.engine = "BLENDER_WORKBENCH"
        render.image_settings.file_format = "OPEN_EXR"
        render.image_settings.color_depth = "32"
        scene.view_settings.view_transform = "Standard"
        render.filepath = {str(tmp_path / 'composited.exr')!r}
        bpy.ops.render.render(write_still=True)
        report(resolution=resolution, notes=notes)
    """, tmp_path)
    assert result["resolution"] == [40, 30, 50]
    assert len(result["notes"]) == 1 and "24x16" in result["notes"][0] and "20x15" in result["notes"][0]
    composited = read_exr(tmp_path / "composited.exr")
    assert composited.shape == (15, 20, 4)
    # Fitted, not cropped or stretched: the image spans the width with its colour, and its
    # aspect ratio keeps it 20 * 16 / 24 rows high in the 15 rows of the frame.
    np.testing.assert_allclose(composited[7, 1:-1], np.tile(COLOUR, (18, 1)), atol=1e-5)
    np.testing.assert_allclose(composited[..., 3].sum(axis=0), 20 * 16 / 24, atol=0.1)  # 15 if not fitted
