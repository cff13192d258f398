"""Issue 28's trial, rerunnable: bad inputs and faults against `rpnn render|compare` and
the model files, each with a known good file at -o beforehand, run as subprocesses.

    .venv/bin/python tests/hostile_trial.py [--only NAME...]

Prints one line per case and a table: clean (exit 2 with a message and its fix, or exit
0 with a finite image where the input is valid), data loss, hang, traceback, wrong
success, unclear. Cases owned by another part of the work are marked with the owner."""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from scenes import box_matrix, make_odd, scene_dict, set_at, write_grid, write_scene  # noqa: E402

from rpnn.image_io import read_exr, write_exr  # noqa: E402
from rpnn.volume.vdb import openvdb_module  # noqa: E402

GOOD = b"known good EXR"
HANG_SECONDS = 120


@dataclass
class Case:
    name: str
    group: str
    setup: Callable[[Path], list[str]]  # returns the argv after `rpnn`
    valid: bool = False  # the input is acceptable: exit 0 with a finite image is clean
    words: tuple[str, ...] = ()  # an exit-2 message must name these
    owner: str = ""
    limit_file_size: int | None = None
    inputs: list[Path] = field(default_factory=list)


def _vdb(folder: Path, values=None, name="grid.vdb") -> Path:
    return write_grid(folder, np.ones((4, 4, 4), np.float32) if values is None else values, name)


def _scene(folder: Path, vdb: Path | None = None, edit: Callable[[dict], None] | None = None,
           name: str = "scene.json") -> Path:
    data = scene_dict(str(vdb or _vdb(folder)), box_matrix(1.0, 4), samples=1,
                      suns=[{"direction": [0, 0, -1], "irradiance": [1, 1, 1]}])
    if edit:
        edit(data)
    return write_scene(folder, data, name)


def _render(folder: Path, scene: Path, *extra: str) -> list[str]:
    return ["render", str(scene), "-o", str(folder / "out.exr"), "--progress", "none", *extra]


def _grid_value(folder: Path, value: float) -> list[str]:
    vdb = openvdb_module()
    grid = vdb.FloatGrid()
    grid.copyFromArray(np.ones((4, 4, 4), np.float32))
    grid.getAccessor().setValueOn((1, 1, 1), value)
    grid.name = "density"
    vdb.write(str(folder / "v.vdb"), grids=[grid])
    return _render(folder, _scene(folder, folder / "v.vdb"))


def _damaged_vdb(folder: Path, damage: str) -> list[str]:
    rng = np.random.default_rng(0)
    data = _vdb(folder, rng.random((16, 16, 16), dtype=np.float32) + 0.1, "src.vdb").read_bytes()
    if damage == "truncated":
        data = data[: len(data) // 2]
    else:
        flipped = bytearray(data)
        for i in range(len(flipped) // 3, len(flipped), 97):
            flipped[i] ^= 0xFF
        data = bytes(flipped)
    (folder / "bad.vdb").write_bytes(data)
    return _render(folder, _scene(folder, folder / "bad.vdb"))


def _far_voxels(folder: Path) -> list[str]:
    vdb = openvdb_module()
    grid = vdb.FloatGrid()
    grid.getAccessor().setValueOn((0, 0, 0), 1.0)
    grid.getAccessor().setValueOn((100000, 100000, 100000), 1.0)
    grid.name = "density"
    vdb.write(str(folder / "far.vdb"), grids=[grid])
    return _render(folder, _scene(folder, folder / "far.vdb"))


def _model(folder: Path, edit_description=None, nan_weights=False) -> Path:
    import torch

    from rpnn.neural.descriptor import DescriptorConfig
    from rpnn.neural.model_io import ModelFile, save_model
    from rpnn.neural.network import NetworkConfig, RadiancePredictor

    network = RadiancePredictor(NetworkConfig(levels=2, width=8))
    if nan_weights:
        with torch.no_grad():
            network.head[-1].bias[:] = float("nan")
    path = folder / "m.safetensors"
    domain = {"albedo": [0.98, 1.0], "phase": {"type": "henyey_greenstein", "g": 0.0, "tolerance": 0.1},
              "cloud_size_mfp": [0.0, 1e3]}
    save_model(path, ModelFile(network, DescriptorConfig(2, 0.5), domain=domain))
    if edit_description:
        json_path = path.with_suffix(".json")
        json_path.write_bytes(edit_description(json_path.read_bytes()))
    return path


def _rpnn(folder: Path, model: Path) -> list[str]:
    scene = _scene(folder, edit=lambda d: d["volumes"][0].update(albedo=[0.99] * 3))
    return _render(folder, scene, "--method", "rpnn", "--model", str(model))


def _set_type(text: bytes) -> bytes:
    description = json.loads(text)
    description["network"]["width"] = "8"
    return json.dumps(description).encode()


def _compare(folder: Path, test: np.ndarray, reference: np.ndarray, *extra: str) -> list[str]:
    write_exr(folder / "t.exr", test)
    write_exr(folder / "r.exr", reference)
    return ["compare", str(folder / "t.exr"), str(folder / "r.exr"), *extra]


def _scene_file_that_is(folder: Path, kind: str) -> list[str]:
    path = folder / "odd.json"
    if kind == "utf8":
        path.write_bytes(b'{"format": "rpnn-scene\xff"}')
    elif kind == "nested":
        path.write_text("[" * 100000 + "]" * 100000)
    else:
        make_odd(path, kind)
    return _render(folder, path)


def _vdb_that_is(folder: Path, kind: str) -> list[str]:
    path = folder / "odd.vdb"
    make_odd(path, kind)
    return _render(folder, _scene(folder, path))


def _readonly_preview(folder: Path) -> list[str]:
    ro = folder / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    if os.access(ro, os.W_OK) and os.geteuid() == 0:
        ro = Path("/sys")  # root ignores mode bits; sysfs refuses new files
    return _render(folder, _scene(folder), "--preview", str(ro / "p.png"))


def _link(folder: Path, target: Path, name: str) -> Path:
    (folder / name).symlink_to(target)
    return folder / name


def _edit(path, value):
    return lambda data: set_at(data, path, value)


ones = np.ones((4, 4, 4), np.float32)
nan_image = ones.copy()
nan_image[1, 1, 1] = np.nan

CASES = [
    # data loss
    Case("-o is the scene file", "data loss",
         lambda f: ["render", str(s := _scene(f)), "-o", str(s), "--progress", "none"],
         words=("must end in .exr",)),
    Case("-o is a link to the scene file", "data loss",
         lambda f: ["render", str(s := _scene(f)), "-o", str(_link(f, s, "s.exr")), "--progress", "none"],
         words=("scene file",)),
    Case("-o is the input VDB", "data loss",
         lambda f: ["render", str(_scene(f)), "-o", str(_link(f, f / "grid.vdb", "v.exr")),
                                                        "--progress", "none"], words=("VDB",)),
    Case("-o is a hard link to the VDB", "data loss",
         lambda f: (os.link(_vdb(f), f / "h.exr"), ["render", str(_scene(f, f / "grid.vdb")), "-o", str(f / "h.exr"),
                                                     "--progress", "none"])[1], words=("VDB",)),
    Case("--preview equal to -o", "data loss",
         lambda f: _render(f, _scene(f), "--preview", str(_link(f, f / "out.exr", "o.png"))), words=("same file",)),
    Case("compare --diff equal to the reference", "data loss",
         lambda f: _compare(f, ones, ones * 2, "--diff", str(f / "r.exr")), words=("reference",)),
    Case("--preview in a read-only folder", "data loss", _readonly_preview, words=("cannot write",)),
    # hang
    Case("grid value 1e30", "hang", lambda f: _grid_value(f, 1e30), valid=True, owner="kernels"),
    Case("grid value 3e38", "hang", lambda f: _grid_value(f, 3e38), valid=True, owner="kernels"),
    Case("samples 2^64", "hang", lambda f: _render(f, _scene(f), "--samples", str(2**64)), words=("--samples",)),
    Case("render.samples 2^40 in the scene", "hang",
         lambda f: _render(f, _scene(f, edit=_edit(["render", "samples"], 2**40))),
         words=("samples",)),
    # crash / traceback
    Case("truncated VDB", "crash", lambda f: _damaged_vdb(f, "truncated"), words=("volumes[0].vdb",)),
    Case("byte-flipped VDB", "crash", lambda f: _damaged_vdb(f, "flipped"), valid=True, words=("volumes[0].vdb",)),
    Case("resolution 100000^2", "crash",
         lambda f: _render(f, _scene(f, edit=_edit(["camera", "resolution"], [100000] * 2))),
         words=("65536", "lower the resolution"), owner="schema"),
    Case("resolution 60000^2 (under the format's limit, over the memory budget)", "crash",
         lambda f: _render(f, _scene(f, edit=_edit(["camera", "resolution"], [60000] * 2))),
         words=("60000x60000", "--max-memory")),
    Case("two voxels 100000 apart", "crash", _far_voxels, words=("PiB", "crop")),
    Case("seed 2^70 (option)", "crash", lambda f: _render(f, _scene(f), "--seed", str(2**70)), words=("--seed",)),
    Case("seed 2^70 (scene file)", "crash", lambda f: _render(f, _scene(f, edit=_edit(["render", "seed"], 2**70))),
         words=("seed",)),
    Case("model sidecar with a wrong type", "crash", lambda f: _rpnn(f, _model(f, _set_type)), words=("width",)),
    Case("model sidecar invalid UTF-8", "crash", lambda f: _rpnn(f, _model(f, lambda t: t[:20] + b"\xff\xfe" + t[20:])),
         words=("UTF-8",)),
    Case("model sidecar deeply nested", "crash", lambda f: _rpnn(f, _model(f, lambda t: b"[" * 100000 + b"]" * 100000)),
         words=("nested",)),
    Case("scene file invalid UTF-8", "crash", lambda f: _scene_file_that_is(f, "utf8"), owner="schema"),
    Case("scene file deeply nested", "crash", lambda f: _scene_file_that_is(f, "nested"), owner="schema"),
    Case("disk full (RLIMIT_FSIZE 4 KiB)", "crash",
         lambda f: _render(f, _scene(f, edit=lambda d: d["camera"].update(resolution=[96, 96]))),
         words=("File too large",), limit_file_size=4096),
    Case("-o a directory", "crash",
         lambda f: ((f / "dir.exr").mkdir(), _render(f, _scene(f), "-o", str(f / "dir.exr")))[1],
         words=("is a folder",)),
    # wrong success
    Case("albedo 1.5", "wrong success",
         lambda f: _render(f, _scene(f, edit=_edit(["volumes", 0, "albedo"], [1.5] * 3))),
         owner="schema"),
    Case("irradiance 1e308", "wrong success",
         lambda f: _render(f, _scene(f, edit=_edit(["suns", 0, "irradiance"], [1e308] * 3))), words=("irradiance",)),
    Case("model with NaN weights", "wrong success", lambda f: _rpnn(f, _model(f, nan_weights=True)), words=("NaN",)),
    Case("compare with a NaN image", "wrong success", lambda f: _compare(f, nan_image, ones), words=("NaN",)),
    Case("compare with a black reference", "wrong success", lambda f: _compare(f, ones, ones * 0),
         words=("black",)),
    Case("pixel aspect 0", "wrong success",
         lambda f: _render(f, _scene(f, edit=_edit(["camera", "pixel_aspect"], [0, 1]))), owner="schema"),
    Case("pixel aspect negative", "wrong success",
         lambda f: _render(f, _scene(f, edit=_edit(["camera", "pixel_aspect"], [-1, 1]))), owner="schema"),
    Case("unknown scene key", "wrong success",
         lambda f: _render(f, _scene(f, edit=_edit(["camera", "focal_lenght"], 5))),
         owner="schema"),
    Case("EXR under a .png name", "wrong success", lambda f: ["render", str(_scene(f)), "-o", str(f / "x.png")],
         words=("must end in .exr",)),
    # unclear
    Case("NaN in a matrix", "unclear",
         lambda f: _render(f, _scene(f, edit=_edit(["volumes", 0, "index_to_world"], [[float("nan")] * 4] * 3
                                                   + [[0, 0, 0, 1]]))), words=("NaN",), owner="schema"),
    Case("VDB is a directory", "unclear", lambda f: _vdb_that_is(f, "folder"), words=("is a folder",)),
    Case("VDB is a symlink loop", "unclear", lambda f: _vdb_that_is(f, "loop"), words=("symlink loop",)),
    Case("VDB is a FIFO", "unclear", lambda f: _vdb_that_is(f, "fifo"), words=("not a regular file",)),
    Case("scene file is a directory", "unclear", lambda f: _scene_file_that_is(f, "folder"), words=("directory",),
         owner="schema"),
    Case("scene file is a symlink loop", "unclear", lambda f: _scene_file_that_is(f, "loop"), words=("loop",),
         owner="schema"),
    Case("scene file is a FIFO", "unclear", lambda f: _scene_file_that_is(f, "fifo"), words=("FIFO",), owner="schema"),
    Case("compare input is a directory", "unclear",
         lambda f: ((f / "d.exr").mkdir(), _compare(f, ones, ones))[1][:1] + [str(f / "d.exr"), str(f / "r.exr")],
         words=("is a folder",)),
    # a valid render for contrast
    Case("valid scene", "control", lambda f: _render(f, _scene(f), "--preview", str(f / "p.png")), valid=True),
]


def _snapshot(folder: Path) -> dict[str, bytes]:
    files = {}
    for path in folder.rglob("*"):
        try:
            if path.is_file() and not path.is_symlink():
                files[str(path.relative_to(folder))] = path.read_bytes()
        except OSError:
            pass
    return files


def run_case(case: Case, root: Path) -> tuple[str, str]:
    folder = root / case.name.replace("/", "_").replace(" ", "_")
    folder.mkdir()
    (folder / "out.exr").write_bytes(GOOD)
    argv = case.setup(folder)
    before = _snapshot(folder)
    limit = case.limit_file_size

    def limits():
        if limit:
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    started = time.monotonic()
    try:
        proc = subprocess.run([sys.executable, "-m", "rpnn.cli", *argv], capture_output=True, text=True,
                              timeout=HANG_SECONDS, preexec_fn=limits, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        return "hang", f"still running after {HANG_SECONDS} s"
    seconds = time.monotonic() - started
    after = _snapshot(folder)
    err = proc.stderr
    first = next((line for line in err.splitlines() if line.startswith("rpnn: error:")), err.strip()[-200:])
    changed = [name for name, content in before.items() if after.get(name) != content
               and not (proc.returncode == 0 and name == "out.exr")]
    if changed:
        return "data loss", f"exit {proc.returncode}, changed {changed}"
    if "Traceback" in err or proc.returncode not in (0, 2):
        return "traceback", f"exit {proc.returncode}: {err.strip().splitlines()[-1] if err.strip() else ''}"
    if proc.returncode == 0:
        if not case.valid:
            return "wrong success", f"exit 0 ({seconds:.0f} s)"
        out = Path(argv[argv.index("-o") + 1]) if "-o" in argv else None
        if out is not None and not np.isfinite(read_exr(out)).all():
            return "wrong success", "exit 0 with a non-finite image"
        return "clean", f"exit 0, finite image ({seconds:.0f} s)"
    explained = "fix:" in err or "error: argument" in err  # argparse's own form for a bad option
    if not explained or not all(word in err for word in case.words):
        return "unclear", first
    return "clean", first


def sweep(root: Path) -> Counter:
    """Every field of the property test's scene times every listed bad value (and its
    removal), each in a forked child; the outcomes, and each failure printed."""
    sys.path.insert(0, str(Path(__file__).parent / "backend"))
    import test_hostile_property as prop
    from rpnn.cli import main as rpnn_main

    folder = root / "sweep"
    folder.mkdir()
    base = prop._base(folder)
    warm = folder / "warm.json"
    warm.write_text(json.dumps(base))
    assert rpnn_main(["render", str(warm), "-o", str(folder / "warm.exr"), "--progress", "none"]) == 0
    table = Counter()
    for field_path in prop.FIELDS:
        for value in [*prop.EXTREME_NUMBERS, *prop.WRONG_TYPES, prop.REMOVE]:
            if field_path[-1] == "vdb" and isinstance(value, str) and value:
                continue
            scene_path, out, log = folder / "scene.json", folder / "out.exr", folder / "log.txt"
            scene_path.write_text(json.dumps(prop._mutated(base, field_path, value)))
            out.write_bytes(GOOD)
            status, interrupted = prop._run_forked(["render", str(scene_path), "-o", str(out), "--progress", "none",
                                                    "--threads", "1"], log, prop.SECONDS_PER_EXAMPLE)
            err = log.read_text(errors="replace")
            if status is None:
                outcome, detail = "hang", f"Ctrl-C after {prop.SECONDS_PER_EXAMPLE} s did not end it"
            elif interrupted:
                long_work = prop._long_work(field_path, value) and status == 130
                outcome, detail = ("clean" if long_work else "hang"), f"cancelled after {prop.SECONDS_PER_EXAMPLE} s"
            elif "Traceback" in err or status not in (0, 2):
                outcome, detail = "traceback", err.strip().splitlines()[-1] if err.strip() else f"exit {status}"
            elif status == 0 and not np.isfinite(read_exr(out)).all():
                outcome, detail = "wrong success", "non-finite image"
            elif status == 2 and (out.read_bytes() != GOOD or "fix:" not in err):
                outcome, detail = "unclear", err.strip()[:160]
            else:
                outcome, detail = "clean", ""
            table[outcome] += 1
            if outcome != "clean":
                shown = "removed" if value is prop.REMOVE else repr(value)[:40]
                print(f"  sweep {outcome}: {'.'.join(map(str, field_path))} = {shown}: {detail[:160]}", flush=True)
    return table


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--only", nargs="*", help="case names containing these words")
    parser.add_argument("--sweep", action="store_true", help="also every scene field times every bad value")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="rpnn-trial-"))
    table = Counter()
    try:
        if args.sweep:
            swept = sweep(root)
            print(f"\nsweep, {sum(swept.values())} mutated scenes: "
                  + ", ".join(f"{k} {v}" for k, v in swept.most_common()) + "\n", flush=True)
        for case in CASES:
            if args.only and not any(word in case.name for word in args.only):
                continue
            outcome, detail = run_case(case, root)
            table[outcome] += 1
            owner = f" [{case.owner}]" if case.owner else ""
            print(f"{outcome:>13}  {case.group:>13}  {case.name}{owner}: {detail}", flush=True)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print(f"\n{sum(table.values())} cases: " + ", ".join(f"{k} {v}" for k, v in table.most_common()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
