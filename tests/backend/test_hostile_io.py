"""Hostile files and options: inputs are never outputs, broken files and over-budget
sizes are clear errors, no NaN image leaves with exit 0, and a failing command keeps
every existing file as it was."""

import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from rpnn.cli import main
from rpnn.image_io import read_exr, write_exr
from rpnn.volume.vdb import format_bytes, openvdb_module
from scenes import box_matrix, make_odd, scene_dict, write_grid, write_scene

GOOD = b"previous good render"


@pytest.fixture
def scene(tmp_path):
    vdb = write_grid(tmp_path, np.ones((4, 4, 4), np.float32))
    return write_scene(tmp_path, scene_dict(str(vdb), box_matrix(1.0, 4), samples=1,
                                            suns=[{"direction": [0, 0, -1], "irradiance": [1, 1, 1]}]))


def _render(scene, output, *extra):
    return main(["render", str(scene), "-o", str(output), "--progress", "none", *extra])


def _fails(capsys, status, *words):
    captured = capsys.readouterr()
    err = captured.err
    assert status == 2, err
    assert not captured.out.strip(), captured.out  # no metrics or result line on failure
    assert "rpnn: error:" in err and "fix:" in err and "Traceback" not in err, err
    for word in words:
        assert word in err, err
    return err


def _no_temporaries(folder: Path):
    assert not [p for p in folder.iterdir() if p.name.endswith(".tmp")]


# 1. inputs are never outputs

@pytest.mark.parametrize("target", ["scene", "vdb"])
@pytest.mark.parametrize("link", ["symlink", "hardlink"])
def test_output_that_is_an_input_is_refused(tmp_path, scene, capsys, target, link):
    vdb = tmp_path / "grid.vdb"
    source = scene if target == "scene" else vdb
    alias = tmp_path / "alias.exr"  # -o must end in .exr: the input is reached through a link of that name
    alias.symlink_to(source) if link == "symlink" else os.link(source, alias)
    before = {p: p.read_bytes() for p in (scene, vdb)}
    err = _fails(capsys, _render(scene, alias), "the output would replace an input")
    assert ("the scene file" in err) == (target == "scene") and ("the VDB of volumes[0]" in err) == (target == "vdb")
    assert {p: p.read_bytes() for p in (scene, vdb)} == before


def test_output_equal_to_the_scene_file_itself_is_refused(tmp_path, capsys):
    vdb = write_grid(tmp_path, np.ones((4, 4, 4), np.float32))
    scene = write_scene(tmp_path, scene_dict(str(vdb), box_matrix(1.0, 4), samples=1), "scene.exr")
    before = scene.read_bytes()
    _fails(capsys, _render(scene, scene), "the scene file")
    assert scene.read_bytes() == before


def test_output_named_like_the_vdb_itself_is_refused(tmp_path, capsys):
    vdb = write_grid(tmp_path, np.ones((4, 4, 4), np.float32), "cloud.exr")  # a VDB under an .exr name
    scene = write_scene(tmp_path, scene_dict(str(vdb), box_matrix(1.0, 4), samples=1))
    before = vdb.read_bytes()
    _fails(capsys, _render(scene, vdb), "the VDB of volumes[0]")
    assert vdb.read_bytes() == before


def test_preview_equal_to_output_is_refused(tmp_path, scene, capsys):
    out = tmp_path / "out.exr"
    out.write_bytes(GOOD)
    status = main(["render", str(scene), "-o", str(out), "--preview", str(tmp_path / "x.png"), "--progress", "none"])
    assert status == 0 and (tmp_path / "x.png").read_bytes().startswith(b"\x89PNG")
    capsys.readouterr()
    (tmp_path / "same.png").symlink_to(out)
    out.write_bytes(GOOD)
    _fails(capsys, _render(scene, out, "--preview", str(tmp_path / "same.png")), "are the same file")
    assert out.read_bytes() == GOOD


def test_model_is_never_an_output(tmp_path, scene, capsys):
    model = tmp_path / "m.safetensors"
    model.write_bytes(b"weights")
    (tmp_path / "m.json").write_text("{}")
    (tmp_path / "m.exr").symlink_to(model)
    _fails(capsys, _render(scene, tmp_path / "m.exr", "--method", "rpnn", "--model", str(model)),
           "the model file")
    assert model.read_bytes() == b"weights"


def _unwritable_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "readonly"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        (folder / "probe").touch()
    except PermissionError:
        return folder
    (folder / "probe").unlink()
    return Path("/sys")  # as root every mode bit is writable; sysfs refuses new files even to root


def test_unwritable_preview_fails_before_rendering_and_keeps_the_output(tmp_path, scene, capsys, monkeypatch):
    out = tmp_path / "out.exr"
    out.write_bytes(GOOD)
    import rpnn.render

    def no_render(*args, **kwargs):
        raise AssertionError("rendered before the outputs were checked")

    monkeypatch.setattr(rpnn.render, "render_path_traced", no_render)
    preview = _unwritable_folder(tmp_path) / "preview.png"
    _fails(capsys, _render(scene, out, "--preview", str(preview)), "cannot write to the output folder")
    assert out.read_bytes() == GOOD
    _no_temporaries(tmp_path)


def test_output_that_is_a_folder_fails_before_rendering(tmp_path, scene, capsys):
    folder = tmp_path / "folder.exr"
    folder.mkdir()
    _fails(capsys, _render(scene, folder), "is a folder")
    assert folder.is_dir() and not list(folder.iterdir())


@pytest.mark.parametrize("option, name", [("-o", "out.png"), ("-o", "out"), ("--preview", "p.exr")])
def test_output_names_match_their_format(tmp_path, scene, capsys, option, name):
    argv = ["render", str(scene), "-o", str(tmp_path / "out.exr"), "--progress", "none"]
    argv[argv.index("-o") + 1 if option == "-o" else len(argv):] = (
        [str(tmp_path / name), "--progress", "none"] if option == "-o" else ["--preview", str(tmp_path / name)])
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2 and "must end in" in capsys.readouterr().err
    assert not (tmp_path / name).exists()


def test_compare_diff_equal_to_an_input_is_refused(tmp_path, capsys):
    image = np.ones((4, 4, 4), np.float32)
    test, reference = tmp_path / "t.exr", tmp_path / "r.exr"
    write_exr(test, image)
    write_exr(reference, image * 2)
    before = reference.read_bytes()
    status = main(["compare", str(test), str(reference), "--diff", str(reference)])
    _fails(capsys, status, "the reference image")
    assert reference.read_bytes() == before


# 2. options within the kernels' integer range

@pytest.mark.parametrize("option, value", [("--samples", str(2**64)), ("--samples", str(2**31)),
                                           ("--seed", str(2**70)), ("--seed", "-1"), ("--max-bounces", str(2**40)),
                                           ("--direct-samples", str(2**40)), ("--max-memory", "nan"),
                                           ("--max-memory", "0")])
def test_out_of_range_options_are_refused(tmp_path, scene, capsys, option, value):
    with pytest.raises(SystemExit) as exit_:
        _render(scene, tmp_path / "out.exr", option, value)
    assert exit_.value.code == 2 and option in capsys.readouterr().err


@pytest.mark.parametrize("seed", [0, 2**63 - 1])
def test_extreme_seeds_render(tmp_path, scene, seed):
    assert _render(scene, tmp_path / "out.exr", "--seed", str(seed)) == 0
    assert np.isfinite(read_exr(tmp_path / "out.exr")).all()


# 3. memory budgets before allocation

def test_huge_resolution_is_refused_before_allocation(tmp_path, capsys):
    vdb = write_grid(tmp_path, np.ones((4, 4, 4), np.float32))
    data = scene_dict(str(vdb), box_matrix(1.0, 4), samples=1)
    data["camera"]["resolution"] = [60000, 60000]  # within the format's 65536, far over any machine's memory
    out = tmp_path / "out.exr"
    out.write_bytes(GOOD)
    _fails(capsys, _render(write_scene(tmp_path, data), out), "60000x60000", "GiB", "memory limit",
           "--max-memory")
    assert out.read_bytes() == GOOD


def test_far_apart_voxels_are_refused_before_the_dense_copy(tmp_path, capsys):
    vdb_module = openvdb_module()
    grid = vdb_module.FloatGrid()
    grid.getAccessor().setValueOn((0, 0, 0), 1.0)
    grid.getAccessor().setValueOn((100000, 100000, 100000), 1.0)
    grid.name = "density"
    vdb = tmp_path / "far.vdb"
    vdb_module.write(str(vdb), grids=[grid])
    scene = write_scene(tmp_path, scene_dict(str(vdb), box_matrix(1.0, 4), samples=1))
    _fails(capsys, _render(scene, tmp_path / "out.exr"), "100001x100001x100001", "PiB", "crop")


def test_max_memory_overrides_the_limit(tmp_path, scene, capsys):
    _fails(capsys, _render(scene, tmp_path / "out.exr", "--max-memory", "1e-5"), "16x16 image", "64 KiB",
           "10.5 KiB")
    assert _render(scene, tmp_path / "out.exr", "--max-memory", "0.01") == 0


# 5. no NaN or inf leaves with exit 0

def test_overflowing_irradiance_is_an_error_not_a_nan_image(tmp_path, capsys):
    vdb = write_grid(tmp_path, np.ones((4, 4, 4), np.float32))
    scene = write_scene(tmp_path, scene_dict(str(vdb), box_matrix(1.0, 4), samples=2,
                                             suns=[{"direction": [0, 0, -1], "irradiance": [1e308, 1e308, 1e308]}]))
    out = tmp_path / "out.exr"
    out.write_bytes(GOOD)
    err = _fails(capsys, _render(scene, out))
    # the scene parser may refuse the value itself; if it does not, the render check must
    assert "irradiance" in err
    assert out.read_bytes() == GOOD


def test_non_finite_pixels_name_the_cause(tmp_path, scene, capsys, monkeypatch):
    import rpnn.render

    real = rpnn.render.render_path_traced

    def with_a_nan(*args, **kwargs):
        result = real(*args, **kwargs)
        result.rgba[3, 5, 1] = np.nan
        result.rgba[0, 0, 0] = np.inf
        return result

    monkeypatch.setattr(rpnn.render, "render_path_traced", with_a_nan)
    out = tmp_path / "out.exr"
    out.write_bytes(GOOD)
    _fails(capsys, _render(scene, out), "2 non-finite pixels (NaN or infinite)", "largest sun irradiance is 1")
    assert out.read_bytes() == GOOD
    _no_temporaries(tmp_path)


@pytest.mark.parametrize("bad", ["nan_test", "inf_reference", "black_reference"])
def test_compare_refuses_undefined_metrics(tmp_path, capsys, bad):
    test, reference = np.ones((4, 4, 4), np.float32), np.ones((4, 4, 4), np.float32)
    if bad == "nan_test":
        test[1, 1, 0] = np.nan
    elif bad == "inf_reference":
        reference[2, 2, 2] = np.inf
    else:
        reference[..., :3] = 0.0
    write_exr(tmp_path / "t.exr", test)
    write_exr(tmp_path / "r.exr", reference)
    err = _fails(capsys, main(["compare", str(tmp_path / "t.exr"), str(tmp_path / "r.exr"), "--json"]))
    assert ("black" in err) == (bad == "black_reference") and ("NaN or infinite" in err) == (bad != "black_reference")


@pytest.mark.parametrize("brightest, defined", [(1e-30, False), (1.0e-7, False), (1.3e-7, True), (1.0, True)])
def test_compare_a_nearly_black_reference(tmp_path, capsys, brightest, defined):
    # flip_evaluator would end the process (exit 255) on the too-dark ones
    reference = np.zeros((4, 4, 4), np.float32)
    reference[0, 0, :3] = brightest
    write_exr(tmp_path / "t.exr", np.ones((4, 4, 4), np.float32))
    write_exr(tmp_path / "r.exr", reference)
    status = main(["compare", str(tmp_path / "t.exr"), str(tmp_path / "r.exr"), "--json"])
    if defined:
        assert status == 0 and json.loads(capsys.readouterr().out)["flip"] > 0.5
    else:
        _fails(capsys, status, "black or nearly")


# 6. broken files are clear errors

def _vdb_bytes(tmp_path) -> bytes:
    rng = np.random.default_rng(1)
    return write_grid(tmp_path, rng.random((16, 16, 16), dtype=np.float32) + 0.1, "source.vdb").read_bytes()


@pytest.mark.parametrize("damage", ["truncated", "truncated_header", "byte_flipped", "not_a_vdb", "empty"])
def test_damaged_vdb_is_a_clear_error(tmp_path, capsys, damage):
    data = _vdb_bytes(tmp_path)
    if damage == "truncated":
        data = data[:len(data) // 2]
    elif damage == "truncated_header":
        data = data[:40]
    elif damage == "byte_flipped":
        flipped = bytearray(data)
        for i in range(len(flipped) // 3, len(flipped), 97):
            flipped[i] ^= 0xFF
        data = bytes(flipped)
    elif damage == "not_a_vdb":
        data = b"\x89PNG\r\n\x1a\n" + bytes(200)
    else:
        data = b""
    vdb = tmp_path / "damaged.vdb"
    vdb.write_bytes(data)
    scene = write_scene(tmp_path, scene_dict(str(vdb), box_matrix(1.0, 16), samples=1))
    out = tmp_path / "out.exr"
    out.write_bytes(GOOD)
    status = _render(scene, out)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if status == 0:  # a flip inside voxel values can leave a valid file of other densities
        assert damage == "byte_flipped" and np.isfinite(read_exr(out)).all()
    else:
        assert status == 2 and "volumes[0].vdb" in err and "fix:" in err, err
        assert out.read_bytes() == GOOD


def _within(seconds: int, run):
    """run() in this thread, failing the test if it takes over `seconds` (a blocked open)."""
    def blocked(signum, frame):
        raise TimeoutError(f"still running after {seconds} s: a FIFO was opened?")

    previous = signal.signal(signal.SIGALRM, blocked)
    signal.alarm(seconds)
    try:
        return run()
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


@pytest.mark.parametrize("kind, words", [("folder", "is a folder"), ("fifo", "not a regular file"),
                                         ("loop", "symlink loop"), ("missing", "does not exist")])
def test_vdb_that_is_not_a_file_is_named_and_never_opened(tmp_path, capsys, kind, words):
    vdb = tmp_path / "odd.vdb"
    make_odd(vdb, kind)
    scene = write_scene(tmp_path, scene_dict(str(vdb), box_matrix(1.0, 4), samples=1))
    status = _within(60, lambda: _render(scene, tmp_path / "out.exr"))
    _fails(capsys, status, "volumes[0].vdb", words)


@pytest.mark.parametrize("kind, words", [("folder", "is a folder"), ("fifo", "not a regular file"),
                                         ("loop", "symlink loop"), ("garbage", "not a readable OpenEXR")])
def test_compare_input_that_is_not_an_exr(tmp_path, capsys, kind, words):
    write_exr(tmp_path / "r.exr", np.ones((4, 4, 4), np.float32))
    test = tmp_path / "t.exr"
    if kind == "garbage":
        test.write_bytes(b"\x76\x2f\x31\x01" + bytes(100))
    else:
        make_odd(test, kind)
    _fails(capsys, _within(60, lambda: main(["compare", str(test), str(tmp_path / "r.exr")])), words)


@pytest.mark.parametrize("ratio", [1e13, 1e-13])
def test_an_ill_conditioned_grid_transform_is_refused(tmp_path, capsys, ratio):
    vdb = write_grid(tmp_path, np.ones((4, 4, 4), np.float32))
    matrix = box_matrix(1.0, 4)
    matrix[1][1] *= ratio  # a scale ratio the format accepts (not singular) whose inverse is useless
    scene = write_scene(tmp_path, scene_dict(str(vdb), matrix, samples=1))
    _fails(capsys, _within(60, lambda: _render(scene, tmp_path / "out.exr")), "volumes[0].index_to_world",
           "too skewed")


def test_a_message_quoting_undecodable_text_still_prints(tmp_path, scene, capfd):
    data = json.loads(scene.read_text())
    data["volumes"][0]["grid"] = "\udcff"
    scene.write_text(json.dumps(data))
    status = main(["render", str(scene), "-o", str(tmp_path / "out.exr"), "--progress", "none"])
    err = capfd.readouterr().err
    assert status == 2 and "no grid named '\\udcff'" in err and "Traceback" not in err, err


def test_absurd_byte_counts_format_without_overflow():
    # a VDB's active box can span 2^32 voxels a side: 6e29 bytes, past every unit
    assert format_bytes(8 * 2**96) == "5.63e+14 PiB"
    assert format_bytes(10**400) == "about 10^400 B"


def test_the_rpnn_renderer_budgets_more_per_pixel(tmp_path, scene, capsys):
    # 16x16 pixels: 64 KiB path-traced, 384 KiB with the RPNN's per-pixel network queries
    assert _render(scene, tmp_path / "out.exr", "--max-memory", str(200 / 2**20)) == 0
    capsys.readouterr()
    _fails(capsys, _render(scene, tmp_path / "out.exr", "--max-memory", str(200 / 2**20), "--method", "rpnn"),
           "16x16 image needs about 384 KiB")
