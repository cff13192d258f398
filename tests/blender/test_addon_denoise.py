"""The add-on's Denoise option reaches the backend and is recorded in the render."""

import json

import numpy as np
import OpenEXR

from blender_run import run_blender
from rpnn.image_io import read_exr
from test_addon import RENDER


def _record(path) -> dict:
    with OpenEXR.File(str(path)) as exr:
        return json.loads(exr.header()["rpnn_denoise"])


def test_denoise_option_denoises_the_backend_render(tmp_path):
    raw_out, denoised_out = tmp_path / "raw.exr", tmp_path / "denoised.exr"
    result = run_blender(RENDER + f"""
        scene, volume = basic_scene({str(tmp_path)!r})
        raw = attempt(method="PATH_TRACE", samples=2, filepath={str(raw_out)!r})
        scene.rpnn.denoise = True
        denoised = attempt(method="PATH_TRACE", samples=2, filepath={str(denoised_out)!r})
        report(raw=raw, denoised=denoised)
    """, tmp_path)
    assert result["raw"][0] == ["FINISHED"] and result["denoised"][0] == ["FINISHED"], result
    assert _record(raw_out) == {"denoiser": "off"}
    assert _record(denoised_out)["denoiser"] == "oidn"
    raw, denoised = read_exr(raw_out), read_exr(denoised_out)
    np.testing.assert_array_equal(denoised[..., 3], raw[..., 3])  # same seed and samples; alpha as rendered
    assert np.abs(denoised[..., :3] - raw[..., :3]).max() > 1e-3
