"""The scene format module (rpnn.scene.schema): its validation as the backend's reader
sees it, the file checks, the writer's round trip, and docs/scene-format.md against it."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rpnn.cli import main
from rpnn.errors import RpnnError
from rpnn.scene import schema
from rpnn.scene.format import RenderSettings, load_scene_file, parse_scene
from scenes import box_matrix, scene_dict, with_value, write_grid

REPO = Path(__file__).resolve().parents[2]
SCHEMA_FILE = REPO / "backend" / "rpnn" / "scene" / "schema.py"


@pytest.fixture
def good(tmp_path):
    vdb = write_grid(tmp_path, np.ones((4, 4, 4), np.float32))
    return scene_dict(str(vdb), box_matrix(1.0, 4), samples=1,
                      suns=[{"direction": [0, 0, -1], "irradiance": [1, 1, 1], "angle": 0.01}])


def _error(data) -> str:
    with pytest.raises(RpnnError) as info:
        parse_scene(data)
    return str(info.value)


@pytest.mark.parametrize("path, value, words", [
    (["volumes", 0, "albedo"], [1.5, 0.5, 0.5], ["'volumes[0].albedo[0]' is 1.5", "<= 1"]),
    (["volumes", 0, "albedo"], [0.5, -0.1, 0.5], ["'volumes[0].albedo[1]' is -0.1", ">= 0"]),
    (["camera", "pixel_aspect"], [0, 1], ["'camera.pixel_aspect[0]' is 0.0", ">= 1"]),
    (["camera", "pixel_aspect"], [1, -2], ["'camera.pixel_aspect[1]' is -2.0", ">= 1"]),
    (["camera", "pixel_aspect"], [1, 300], ["'camera.pixel_aspect[1]' is 300.0", "<= 200"]),
    (["camera", "focal_length_mm"], 0.5, ["'camera.focal_length_mm' is 0.5", ">= 1"]),
    (["camera", "sensor_width_mm"], 1e300, ["'camera.sensor_width_mm' is 1e+300", "1e15"]),
    (["camera", "ortho_scale"], 0, ["'camera.ortho_scale' is 0.0", "> 0"]),
    (["render", "seed"], 2**70, ["'render.seed' is 1180591620717411303424", "2^63 - 1"]),
    (["render", "seed"], -1, ["'render.seed' is -1"]),
    (["render", "samples"], 2**64, ["'render.samples'", "2^31 - 1"]),
    (["render", "samples"], 16.0, ["'render.samples' must be a whole number"]),
    (["render", "max_bounces"], True, ["'render.max_bounces' must be a whole number"]),
    (["volumes", 0, "index_to_world", 1, 2], float("nan"), ["'volumes[0].index_to_world[1][2]' is NaN"]),
    (["camera", "camera_to_world", 0, 3], float("inf"), ["'camera.camera_to_world[0][3]' is infinite"]),
    (["volumes", 0, "density"], 10**400, ["'volumes[0].density' is infinite"]),
    (["volumes", 0, "density"], "1", ["'volumes[0].density' must be a number"]),
    (["suns", 0, "irradiance"], [1e308, 1, 1], ["'suns[0].irradiance[0]' is 1e+308", "1e20"]),
    (["sky", "radiance"], [1, float("nan"), 1], ["'sky.radiance[1]' is NaN"]),
    (["suns", 0, "angle"], 4.0, ["'suns[0].angle' is 4.0", "π"]),
    (["volumes", 0, "phase", "g"], 1.0, ["'volumes[0].phase.g' is 1.0", "0.999"]),
    (["volumes", 0, "phase"], {"type": "mie", "diameter_um": 0}, ["'volumes[0].phase.diameter_um' is 0.0"]),
    (["camera", "resolution"], [70000, 16], ["'camera.resolution'", "65536"]),
    (["camera", "sensor_fit"], "diagonal", ["'camera.sensor_fit' is 'diagonal'", "horizontal"]),
    (["volumes", 0, "vdb"], "", ["'volumes[0].vdb' is empty"]),
    (["volumes", 0, "vdb"], "a\0b.vdb", ["'volumes[0].vdb' contains a NUL character"]),
    (["volumes", 0, "phase"], {"g": 0.5}, ["'volumes[0].phase.type' is missing"]),
])
def test_every_number_is_checked_for_type_finiteness_and_range(good, path, value, words):
    message = _error(with_value(good, path, value))
    for word in words:
        assert word in message, message


def test_a_tiny_voxel_is_not_singular_but_a_flat_axis_is(good):
    tiny = [[1e-6, 0, 0, 0], [0, 1e-6, 0, 0], [0, 0, 1e-6, 0], [0, 0, 0, 1]]
    assert parse_scene(with_value(good, ["volumes", 0, "index_to_world"], tiny)).volumes[0].index_to_world[0, 0] == 1e-6
    for flat in ([[1, 1, 0, 0], [0, 1e-12, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],  # two axes (columns) parallel
                 [[1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]):  # a zero scale
        assert "singular" in _error(with_value(good, ["volumes", 0, "index_to_world"], flat))


def test_total_light_is_bounded_so_a_render_cannot_overflow_float32(good):
    # Each sun alone is within the bound, their sum is not.
    suns = [{"direction": [0, 0, -1], "irradiance": [6e19, 0, 0]}] * 2
    message = _error(with_value(good, ["suns"], suns))
    assert "1.2e+20 in R" in message and "float32" in message
    parse_scene(with_value(good, ["suns"], suns[:1]))


@pytest.mark.parametrize("path, key, suggestion", [
    (["render"], "sampels", "samples"),
    (["camera"], "focal_lenght_mm", "focal_length_mm"),
    ([], "volume", "volumes"),
    (["volumes", 0], "albdeo", "albedo"),
    (["suns", 0], "irradience", "irradiance"),
    (["volumes", 0, "phase"], "diameter_um", None),  # a Henyey-Greenstein phase takes no diameter
])
def test_unknown_keys_are_errors_that_suggest_the_nearest(good, path, key, suggestion):
    data = json.loads(json.dumps(good))
    target = data
    for step in path:
        target = target[step]
    target[key] = 1
    message = _error(data)
    where = ".".join(str(p) for p in path).replace(".0", "[0]")
    assert f"unknown field '{where + '.' if where else ''}{key}'" in message, message
    if suggestion:
        assert f"did you mean '{suggestion}'?" in message
    else:
        assert "did you mean" not in message and "takes: type, g" in message


def test_a_key_given_twice_is_an_error(tmp_path, good):
    text = json.dumps(good).replace('"samples": 1', '"samples": 1, "samples": 2')
    path = tmp_path / "twice.json"
    path.write_text(text)
    with pytest.raises(RpnnError, match="'samples' appears twice"):
        load_scene_file(path)


def test_seed_beyond_int64_is_a_clear_cli_error(tmp_path, good, capsys):
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(with_value(good, ["render", "seed"], 2**70)))
    assert main(["render", str(path), "-o", str(tmp_path / "out.exr"), "--progress", "none"]) == 2
    err = capsys.readouterr().err
    assert "'render.seed'" in err and "Traceback" not in err and not (tmp_path / "out.exr").exists()


def _read_error(path: Path) -> str:
    """load_scene_file's message for `path`, in a subprocess so that a blocking open fails the test."""
    code = ("import sys; from rpnn.scene.format import load_scene_file; from rpnn.errors import RpnnError\n"
            "try:\n    load_scene_file(sys.argv[1])\nexcept RpnnError as e:\n    print(e)\n")
    proc = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_scene_paths_that_are_not_files_are_named(tmp_path):
    os.mkfifo(tmp_path / "pipe.json")
    (tmp_path / "folder.json").mkdir()
    os.symlink(tmp_path / "loop_b.json", tmp_path / "loop_a.json")
    os.symlink(tmp_path / "loop_a.json", tmp_path / "loop_b.json")
    os.symlink(tmp_path / "gone.json", tmp_path / "dangling.json")
    assert "is a named pipe (FIFO)" in _read_error(tmp_path / "pipe.json")
    for name, words in (("folder.json", "is a directory"), ("loop_a.json", "is a loop of symbolic links"),
                        ("dangling.json", "which does not exist"), ("missing.json", "does not exist")):
        with pytest.raises(RpnnError, match=words):
            load_scene_file(tmp_path / name)
    with pytest.raises(RpnnError, match="not a regular file"):
        load_scene_file(Path("/dev/null"))


def test_undecodable_files_are_clear_errors(tmp_path, good):
    path = tmp_path / "scene.json"
    path.write_bytes(json.dumps(good).encode().replace(b'"cloud"', b'"cl\xffoud"'))
    with pytest.raises(RpnnError, match=r"not UTF-8 text \(byte 0xff at offset \d+\)"):
        load_scene_file(path)
    path.write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(RpnnError, match="nests lists or objects too deeply"):
        load_scene_file(path)
    path.write_text('{"format": "rpnn-scene", "version": 1, "x": ' + "9" * 5000 + "}")
    with pytest.raises(RpnnError, match="holds a value JSON cannot read"):
        load_scene_file(path)


def test_the_default_max_bounces_is_defined_once(good):
    del good["render"]["max_bounces"]
    assert parse_scene(good).render.max_bounces == schema.DEFAULT_MAX_BOUNCES == RenderSettings().max_bounces
    assert parse_scene({k: v for k, v in good.items() if k != "render"}).render.max_bounces == 256


def test_written_scenes_are_validated_and_read_back_equal(good):
    scene = schema.parse_scene(good)
    assert schema.parse_scene(json.loads(schema.dumps(scene))) == scene
    scene.volumes[0].albedo = (1.0, 1.2, 1.0)
    with pytest.raises(schema.SceneFormatError, match=r"'volumes\[0\].albedo\[1\]' is 1.2"):
        schema.dumps(scene)
    mie = schema.Phase(type="mie", diameter_um=10.0)
    assert schema.to_dict(mie) == {"type": "mie", "diameter_um": 10.0}


def test_the_module_imports_with_the_standard_library_only():
    # As Blender's Python loads it from the extension: by file, with numpy unavailable.
    code = (f"import sys, importlib.util\nsys.modules['numpy'] = None\nbefore = set(sys.modules)\n"
            f"spec = importlib.util.spec_from_file_location('s', {str(SCHEMA_FILE)!r})\n"
            "m = importlib.util.module_from_spec(spec); sys.modules['s'] = m; spec.loader.exec_module(m)\n"
            "new = {n.split('.')[0] for n in set(sys.modules) - before} - {'s'}\n"
            "print(sorted(n for n in new if n not in sys.stdlib_module_names))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == "[]", proc.stdout + proc.stderr


def test_the_addon_links_to_the_same_file():
    link = REPO / "rpnn_addon" / "scene_schema.py"
    assert link.is_symlink() and link.resolve() == SCHEMA_FILE.resolve()


def _doc_tables() -> set[tuple[str, str, str, str]]:
    """(section, field, default, range) of every row of docs/scene-format.md's field tables."""
    rows = set()
    section = None
    for line in (REPO / "docs" / "scene-format.md").read_text().splitlines():
        heading = re.fullmatch(r"## (.*)", line)
        if heading:
            title = heading.group(1)
            section = "" if title == "The file" else title.strip("`") if title.startswith("`") else None
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if section is None or len(cells) < 4 or not cells[0].startswith("`") or cells[0] == "field":
            continue
        rows.add((section, cells[0].strip("`"), cells[1].replace("`", ""), cells[2].replace("`", "")))
    return rows


def test_the_doc_states_every_field_with_the_modules_default_and_range():
    documented = _doc_tables()
    defined = set(schema.field_table())
    assert documented - defined == set(), "in docs/scene-format.md but not (so) in the module"
    assert defined - documented == set(), "in the module but not (so) in docs/scene-format.md"
    assert f"version {schema.FORMAT_VERSION}" in (REPO / "docs" / "scene-format.md").read_text().splitlines()[0]
