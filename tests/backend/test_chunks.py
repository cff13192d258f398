"""Kernels run in chunks of pixels or points (rpnn.tracing.pacing): the results equal one
call over everything, bit for bit, and progress comes per chunk with a time estimate."""

import json

import numpy as np
import pytest

import rpnn.progress
import rpnn.tracing.pacing as pacing
from rpnn.neural.kernels import _camera_collisions_chunk, _scatter_onward_chunk, camera_collisions, scatter_onward
from rpnn.progress import progress_reporter
from rpnn.render import render_path_traced
from rpnn.scene.build import build_render_scene
from rpnn.scene.format import load_scene_file
from rpnn.tracing.image import DELTA_TRACKED, FORCED, _render_samples_chunk, render_samples
from rpnn.tracing.integrator import _inscattered_samples_chunk, inscattered_samples, spread_stride
from rpnn.tracing.pacing import Pacer
from scenes import box_matrix, perspective_camera, scene_dict, write_grid, write_scene

ONE_ITEM_CHUNKS = dict(target_seconds=0.0)  # every chunk holds a single pixel or point


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    folder = tmp_path_factory.mktemp("chunks")
    values = np.random.default_rng(3).uniform(0, 1, (12, 12, 12)).astype(np.float32)
    data = scene_dict(str(write_grid(folder, values)), box_matrix(2.0, 12), density=4.0,
                      suns=[{"direction": [0.3, 0.5, -0.8], "irradiance": [3.0] * 3}], sky=(0.1, 0.2, 0.3),
                      camera=perspective_camera((0, -4, 0), (13, 11), focal_length_mm=30.0))
    return build_render_scene(load_scene_file(write_scene(folder, data)))


def test_render_samples_in_one_pixel_chunks_equal_one_call(scene):
    args, cam = scene.kernel_arguments(), scene.camera.packed()
    codes = np.full((11, 13), DELTA_TRACKED, np.int8)
    codes[:, ::2] = FORCED
    whole = np.zeros((11, 13, 4))
    _render_samples_chunk(*args, cam, 7, 1, 3, 2, codes, 16, whole, spread_stride(11 * 13), 0, 11 * 13)
    chunked = np.zeros((11, 13, 4))
    chunks = []
    render_samples(*args, cam, 7, 1, 3, 2, codes, 16, chunked, Pacer(chunks.append, **ONE_ITEM_CHUNKS))
    assert chunked.tobytes() == whole.tobytes() and whole[..., 3].any()
    # The first chunk before any time is measured, then one pixel of 2 x 2 samples per chunk.
    assert sum(chunks) == 4.0 * 11 * 13 and set(chunks[1:]) == {4.0}


def test_camera_collisions_and_scatter_onward_in_chunks_equal_one_call(scene):
    args, cam = scene.kernel_arguments(), scene.camera.packed()
    forced = np.zeros((11, 13), np.bool_)
    forced[3:6] = True
    results = []
    for chunked in (False, True):
        hit, weight = np.zeros((11, 13), np.bool_), np.zeros((11, 13))
        position, direction = np.zeros((11, 13, 3)), np.zeros((11, 13, 3))
        if chunked:
            camera_collisions(*args, cam, 2, 5, forced, hit, position, direction, weight, Pacer(**ONE_ITEM_CHUNKS))
        else:
            _camera_collisions_chunk(*args, cam, 2, 5, forced, hit, position, direction, weight,
                                     spread_stride(11 * 13), 0, 11 * 13)
        points, views = position[hit], direction[hit]
        n = len(points)
        out = (np.zeros(n, np.bool_), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)))
        values, majorants, rows, _, _ = args
        inputs = (values, majorants, rows, points, views, np.tile(scene.media[0].phase, (n, 1)), np.arange(n), 2, 2,
                  5)
        if chunked:
            scatter_onward(*inputs, *out, Pacer(**ONE_ITEM_CHUNKS))
        else:
            _scatter_onward_chunk(*inputs, *out, spread_stride(n), 0, n)
        results.append([a.tobytes() for a in (hit, weight, position, direction, *out)])
    assert results[0] == results[1] and n > 10


def test_inscattered_samples_in_chunks_equal_one_call(scene):
    values, majorants, rows, suns, sky = scene.kernel_arguments()
    n = 37
    rng = np.random.default_rng(1)
    points = rng.uniform(-0.5, 0.5, (n, 3))
    directions = rng.normal(size=(n, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    inputs = (values, majorants, rows, np.broadcast_to(suns, (n,) + suns.shape).copy(), sky, points, directions,
              np.tile(scene.media[0].phase, (n, 1)), rng.integers(1, 5, n), 4, rng.integers(0, 9, n), 32)
    whole, chunked = (np.zeros((n, 3)), np.zeros((n, 3))), (np.zeros((n, 3)), np.zeros((n, 3)))
    _inscattered_samples_chunk(*inputs, *whole, 0.0, spread_stride(n), 0, n)  # 0.0: the direct sky counted
    inscattered_samples(*inputs, *chunked, Pacer(**ONE_ITEM_CHUNKS))
    assert [a.tobytes() for a in whole] == [a.tobytes() for a in chunked] and whole[0].any()


def test_the_chunk_size_follows_the_measured_time(monkeypatch):
    calls = []
    clock = [0.0]

    def kernel(seconds_per_item, k0, k1):  # a fake kernel on a fake clock
        calls.append(k1 - k0)
        clock[0] += seconds_per_item * (k1 - k0)

    monkeypatch.setattr(pacing.time, "perf_counter", lambda: clock[0])
    Pacer(target_seconds=0.1).run(kernel, 10 ** 6, 2.0, 1e-5)
    assert sum(calls) == 10 ** 6
    assert all(b <= 4 * a for a, b in zip(calls, calls[1:]))  # grows at most 4x a chunk
    steady = calls[calls.index(max(calls)):-1]
    assert len(steady) > 10 and set(steady) <= {9999, 10000}  # then 0.1 s / 1e-5 s per item


def test_progress_comes_per_chunk_and_reaches_the_total(scene):
    reports = []
    render_path_traced(scene, 3, 1, 8, progress=lambda done, total: reports.append((done, total)))
    assert len(reports) > 3 and reports[-1] == (3, 3)
    assert all(b[0] > a[0] for a, b in zip(reports, reports[1:]))
    assert any(done != int(done) for done, _ in reports)  # within a sample pass


def test_a_long_render_announces_its_estimated_time(monkeypatch, capsys):
    clock = [0.0]
    monkeypatch.setattr(rpnn.progress.time, "perf_counter", lambda: clock[0])
    with progress_reporter("lines", "path tracing", 100, "spp") as progress:
        progress(0.5, 100)  # after start-up: kernels loaded
        clock[0] = 1.0
        progress(1.0, 100)  # too early for an estimate
        clock[0] = 3.0
        progress(2.5, 100)  # 2 spp in 3 s: 146.25 s left, 150 s in all
    lines = capsys.readouterr().err.splitlines()
    reports = [json.loads(line) for line in lines if line.startswith("{")]
    assert "remaining_seconds" not in reports[0] and reports[-1]["remaining_seconds"] == pytest.approx(146.2, abs=0.1)
    assert [line for line in lines if not line.startswith("{")] == [
        "rpnn: path tracing: estimated time 2 min (2 min left)"]
