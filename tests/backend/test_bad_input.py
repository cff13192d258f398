"""Bad input: a clear error naming the file or field and the fix, exit status 2, and
no output written (an earlier good output survives)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rpnn.cli import main
from rpnn.image_io import read_exr
from rpnn.volume.vdb import openvdb_module
from scenes import box_matrix, scene_dict, with_value, write_grid, write_scene


@pytest.fixture
def good(tmp_path):
    vdb = write_grid(tmp_path, np.ones((4, 4, 4), np.float32))
    return scene_dict(str(vdb), box_matrix(1.0, 4), samples=1)


def _run(tmp_path, scene, capsys):
    path = tmp_path / "bad.json"
    path.write_text(scene if isinstance(scene, str) else json.dumps(scene))
    output = tmp_path / "out.exr"
    output.write_bytes(b"previous good render")
    status = main(["render", str(path), "-o", str(output), "--progress", "none"])
    err = capsys.readouterr().err
    assert status == 2, err
    assert output.read_bytes() == b"previous good render"
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    return err


def test_good_scene_renders(tmp_path, good, capsys):
    path = write_scene(tmp_path, good)
    samples = 256
    assert main(["render", str(path), "-o", str(tmp_path / "ok.exr"), "--progress", "none",
                 "--samples", str(samples)]) == 0
    image = read_exr(tmp_path / "ok.exr")
    assert image.shape == (16, 16, 4)
    assert (image[..., :3] == 0).all()  # no sun, black sky: nothing to scatter
    assert (image[0, 0, 3], image[-1, -1, 3]) == (0.0, 0.0)  # the corner rays miss the cube
    # The central rays cross the unit cube of density 1, trilinear to zero one voxel beyond
    # the outer voxel centres: optical depth 0.75 + 2 * 0.125 = 1, alpha = 1 - exp(-1).
    centre = image[7:9, 7:9, 3]
    expected = 1.0 - np.exp(-1.0)
    sigma = np.sqrt(expected * (1.0 - expected) / (centre.size * samples))
    assert centre.mean() == pytest.approx(expected, abs=4.0 * sigma)


def test_missing_vdb(tmp_path, good, capsys):
    err = _run(tmp_path, with_value(good, ["volumes", 0, "vdb"], str(tmp_path / "nope.vdb")), capsys)
    assert "volumes[0].vdb" in err and "does not exist" in err and "fix:" in err


def test_unreadable_vdb(tmp_path, good, capsys):
    (tmp_path / "junk.vdb").write_bytes(b"not a vdb at all")
    err = _run(tmp_path, with_value(good, ["volumes", 0, "vdb"], str(tmp_path / "junk.vdb")), capsys)
    assert "not a readable OpenVDB file" in err


def test_missing_grid(tmp_path, good, capsys):
    err = _run(tmp_path, with_value(good, ["volumes", 0, "grid"], "temperature"), capsys)
    assert "no grid named 'temperature'" in err and "density" in err


def test_non_float_grid(tmp_path, good, capsys):
    vdb = openvdb_module()
    grid = vdb.Int32Grid()
    grid.copyFromArray(np.ones((3, 3, 3), np.int32))
    grid.name = "density"
    vdb.write(str(tmp_path / "int.vdb"), grids=[grid])
    err = _run(tmp_path, with_value(good, ["volumes", 0, "vdb"], str(tmp_path / "int.vdb")), capsys)
    assert "not a float grid" in err


@pytest.mark.parametrize("value, words", [(np.nan, "NaN"), (np.inf, "infinite"), (-0.5, "negative")])
def test_bad_density_values(tmp_path, good, capsys, value, words):
    vdb_module = openvdb_module()
    grid = vdb_module.FloatGrid()
    grid.copyFromArray(np.ones((4, 4, 4), np.float32))
    grid.getAccessor().setValueOn((2, 2, 2), float(value))
    grid.name = "density"
    vdb = tmp_path / "badvalues.vdb"
    vdb_module.write(str(vdb), grids=[grid])
    err = _run(tmp_path, with_value(good, ["volumes", 0, "vdb"], str(vdb)), capsys)
    assert words in err


def test_empty_grid(tmp_path, good, capsys):
    vdb = write_grid(tmp_path, np.zeros((4, 4, 4), np.float32), "empty.vdb")
    err = _run(tmp_path, with_value(good, ["volumes", 0, "vdb"], str(vdb)), capsys)
    assert "no active voxels" in err


def test_zero_resolution(tmp_path, good, capsys):
    err = _run(tmp_path, with_value(good, ["camera", "resolution"], [0, 16]), capsys)
    assert "camera.resolution" in err and "zero resolution" in err


def test_malformed_json(tmp_path, capsys):
    err = _run(tmp_path, '{"format": "rpnn-scene", "version": 1,', capsys)
    assert "not valid JSON" in err and "line 1" in err


def test_unknown_version(tmp_path, good, capsys):
    err = _run(tmp_path, with_value(good, ["version"], 99), capsys)
    assert "unknown version 99" in err


def test_zero_length_sun_direction(tmp_path, good, capsys):
    scene = with_value(good, ["suns"], [{"direction": [0, 0, 0], "irradiance": [1, 1, 1]}])
    err = _run(tmp_path, scene, capsys)
    assert "suns[0].direction" in err and "zero length" in err


@pytest.mark.parametrize("path, value, field", [
    (["volumes", 0, "density"], -1.0, "volumes[0].density"),
    (["volumes", 0, "albedo"], [1, 1], "volumes[0].albedo"),
    (["volumes", 0, "phase", "type"], "rayleigh", "volumes[0].phase.type"),
    (["volumes", 0, "index_to_world"], [[0, 0, 0, 0]] * 3 + [[0, 0, 0, 1]], "volumes[0].index_to_world"),
    (["camera", "projection"], "fisheye", "camera.projection"),
    (["render", "samples"], 0, "render.samples"),
    (["volumes"], [], "volumes"),
])
def test_invalid_fields_name_the_field(tmp_path, good, capsys, path, value, field):
    err = _run(tmp_path, with_value(good, path, value), capsys)
    assert f"'{field}'" in err


def test_unwritable_output_folder(tmp_path, good, capsys):
    path = write_scene(tmp_path, good)
    status = main(["render", str(path), "-o", str(tmp_path / "missing" / "out.exr"), "--progress", "none"])
    assert status == 2 and "does not exist" in capsys.readouterr().err


def test_rpnn_with_a_missing_model(tmp_path, good, capsys):
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(with_value(good, ["render", "method"], "rpnn")))
    output = tmp_path / "out.exr"
    status = main(["render", str(path), "-o", str(output), "--model", str(tmp_path / "none.safetensors"),
                   "--progress", "none"])
    assert status == 2 and "does not exist" in capsys.readouterr().err and not output.exists()


def test_rpnn_refuses_a_scene_outside_the_models_domain(tmp_path, good, capsys):
    # HG g = 0.97 is beyond every shipped model's g (the general model's ends at 0.95).
    scene = with_value(with_value(good, ["render", "method"], "rpnn"), ["volumes", 0, "phase", "g"], 0.97)
    err = _run(tmp_path, scene, capsys)
    assert "trained for Henyey-Greenstein" in err and "--method path_trace" in err


def test_the_blender_clouds_measurement_refuses_an_unknown_cloud_or_world(tmp_path):
    script = Path(__file__).parents[2] / "samples" / "measure_blender_clouds.py"
    for option, name in (("--clouds", "cumulus,cirrus"), ("--worlds", "red")):
        proc = subprocess.run([sys.executable, str(script), option, name, "--out", str(tmp_path / "out")],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2 and f"unknown {option[2:-1]} {name.split(',')[-1]}: choose from" in proc.stderr
        assert not (tmp_path / "out").exists()
