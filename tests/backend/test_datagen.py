"""Training data: shards are deterministic, resumable, and hold what the trainer needs."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from rpnn.neural import datagen
from rpnn.cli import main
from rpnn.errors import RpnnError
from rpnn.neural.datagen import DatagenConfig, generate, generate_shard, load_shards, shard_path
from rpnn.neural.model_io import load_model
from rpnn.neural.train import learning_rate

TINY = DatagenConfig(points_per_shard=16, paths_per_point=32, resolution=24, levels=3)


def test_shard_contents_and_determinism():
    a = generate_shard(TINY, "train", 3)
    b = generate_shard(TINY, "train", 3)
    assert a["densities"].shape == (16, 3, 225) and a["densities"].dtype == torch.float16
    assert torch.equal(a["densities"], b["densities"]) and torch.equal(a["target"], b["target"])
    assert (a["target"] >= 0).all() and (a["target"] > 0).any()
    assert (a["densities"].float().amax(dim=(1, 2)) > 0).all()  # every point sits in the cloud
    assert ((a["gamma"] >= 0) & (a["gamma"] <= np.pi)).all()
    sizes = a["cloud_size_mfp"]
    assert TINY.cloud_size_mfp[0] <= float(sizes[0]) <= TINY.cloud_size_mfp[1]


def test_validation_clouds_differ_from_training_clouds():
    train = generate_shard(TINY, "train", 0)
    validation = generate_shard(TINY, "validation", 0)
    assert not torch.equal(train["densities"], validation["densities"])


def test_a_nearly_empty_cloud_is_redrawn(monkeypatch):
    """A random shape can miss the grid; the shard draws another cloud instead of failing."""
    draw = datagen._cloud
    drawn = []

    def first_one_empty(config, rng, split):
        medium = draw(config, rng, split)
        if not drawn:
            medium = dataclasses.replace(medium, values=torch.zeros_like(medium.values))
        drawn.append(medium)
        return medium

    monkeypatch.setattr(datagen, "_cloud", first_one_empty)
    shard = generate_shard(TINY, "train", 2)
    assert len(drawn) == 2 and shard["densities"].shape[0] == TINY.points_per_shard
    assert (shard["densities"].float().amax(dim=(1, 2)) > 0).all()
    assert float(shard["cloud_size_mfp"][0]) == pytest.approx(drawn[1].extinction * 2.0)
    monkeypatch.setattr(datagen, "_cloud", lambda config, rng, split: dataclasses.replace(
        draw(config, rng, split), values=torch.zeros((8, 8, 8))))
    with pytest.raises(RuntimeError, match="train shard 2: 10 random clouds in a row were almost empty"):
        generate_shard(TINY, "train", 2)


def test_generation_is_resumable_and_refuses_mixed_settings(tmp_path):
    assert generate(tmp_path, "train", 2, TINY) == 2
    first = shard_path(tmp_path, 0).read_bytes()
    assert generate(tmp_path, "train", 3, TINY) == 1  # only the missing shard
    assert shard_path(tmp_path, 0).read_bytes() == first
    data = load_shards(tmp_path, levels=2)
    assert data["densities"].shape == (48, 2, 225)
    with pytest.raises(ValueError, match="other settings"):
        generate(tmp_path, "train", 3, DatagenConfig(points_per_shard=8, paths_per_point=32, resolution=24,
                                                     levels=3))
    # A folder from before a setting existed (the shipped data has no relative_ci) resumes
    # with that setting at its default, and is refused with it set.
    config_file = tmp_path / "datagen.json"
    config_file.write_text(json.dumps({k: v for k, v in json.loads(config_file.read_text()).items()
                                       if k != "relative_ci"}))
    assert generate(tmp_path, "train", 4, TINY) == 1
    with pytest.raises(ValueError, match="other settings"):
        generate(tmp_path, "train", 4, dataclasses.replace(TINY, relative_ci=0.5))


def test_confidence_target_spends_more_paths_where_needed(tmp_path):
    config = DatagenConfig(points_per_shard=8, paths_per_point=256, resolution=24, levels=2, relative_ci=0.3)
    shard = generate_shard(config, "train", 1)
    relative = shard["half_width"] / shard["target"].clamp_min(1e-12)
    fixed = generate_shard(DatagenConfig(points_per_shard=8, paths_per_point=32, resolution=24, levels=2),
                           "train", 1)
    assert relative.median() < (fixed["half_width"] / fixed["target"].clamp_min(1e-12)).median()


@pytest.mark.train
def test_cli_datagen_then_train(tmp_path, capsys):
    common = ["--points-per-shard", "16", "--paths-per-point", "16", "--resolution", "24"]
    assert main(["datagen", str(tmp_path / "train"), "--shards", "2", *common]) == 0
    assert main(["datagen", str(tmp_path / "val"), "--split", "validation", "--shards", "1", *common]) == 0
    out = tmp_path / "model"
    assert main(["train", str(tmp_path / "train"), str(tmp_path / "val"), str(out), "--levels", "3",
                 "--width", "8", "--epochs", "2", "--batch", "8"]) == 0
    saved = json.loads((out / "checkpoint.json").read_text())
    assert [h["epoch"] for h in saved["history"]] == [1, 2]
    assert saved["param_groups"][0]["lr"] == pytest.approx(1e-5, rel=0.05)  # the cosine ends at the final rate
    assert (out / "model.safetensors").is_file() and (out / "loss.png").read_bytes()[:4] == b"\x89PNG"
    # An interrupted run (--minutes) resumes from the checkpoint on the same learning-rate
    # curve: the result equals the uninterrupted run's.
    resumed = tmp_path / "resumed"
    train = ["train", str(tmp_path / "train"), str(tmp_path / "val"), str(resumed), "--levels", "3",
             "--width", "8", "--epochs", "2", "--batch", "8"]
    assert main([*train, "--minutes", "0"]) == 0
    assert [h["epoch"] for h in json.loads((resumed / "checkpoint.json").read_text())["history"]] == [1]
    assert main(train) == 0
    assert "resuming after epoch 1" in capsys.readouterr().out
    uninterrupted = load_file(str(out / "checkpoint.safetensors"))
    continued = load_file(str(resumed / "checkpoint.safetensors"))
    assert all(torch.equal(uninterrupted[k], continued[k]) for k in uninterrupted)
    # --seed draws other initial weights and batches (the seed-to-seed spread is measured
    # in docs/rpnn.md); the default is seed 0.
    reseeded = tmp_path / "seed1"
    assert main([*train[:3], str(reseeded), *train[4:], "--seed", "1"]) == 0
    other = load_file(str(reseeded / "checkpoint.safetensors"))
    assert not torch.equal(uninterrupted["net.head.5.weight"], other["net.head.5.weight"])
    assert json.loads((reseeded / "checkpoint.json").read_text())["settings"]["seed"] == 1
    # --loss gamma trains on the Gamma deviance (another optimum: other weights) and says
    # so in the model; every epoch records the validation mean ratio.
    gamma = tmp_path / "gamma"
    assert main([*train[:3], str(gamma), *train[4:], "--loss", "gamma"]) == 0
    assert "gamma loss" in capsys.readouterr().out
    assert not torch.equal(uninterrupted["net.head.5.weight"],
                           load_file(str(gamma / "checkpoint.safetensors"))["net.head.5.weight"])
    info = load_model(gamma / "model.safetensors").info
    assert info["loss"] == "gamma" and info["settings"]["loss"] == "gamma" and info["validation_mean_ratio"] >= 0
    assert load_model(out / "model.safetensors").info["loss"] == "log"
    # A checkpoint from before --seed and --loss (neither in its settings) resumes as
    # seed 0 with the log loss.
    checkpoint = json.loads((resumed / "checkpoint.json").read_text())
    del checkpoint["settings"]["seed"], checkpoint["settings"]["loss"]
    (resumed / "checkpoint.json").write_text(json.dumps(checkpoint))
    assert main(train) == 0
    # The epoch count shapes the curve, so resuming with another one is refused.
    assert main([*train[:-4], "--epochs", "3", "--batch", "8"]) == 2
    assert "other settings" in capsys.readouterr().err
    # Training fits the out-of-distribution detector; `rpnn calibrate` refits it in place.
    model = load_model(out / "model.safetensors")
    assert model.distribution is not None and model.info["ood"]["components"] >= 1
    assert main(["calibrate", str(out / "model.safetensors"), str(tmp_path / "train"), str(tmp_path / "val")]) == 0
    assert "validation_flagged_fraction" in json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert load_model(out / "model.safetensors").distribution is not None


def test_learning_rate_decays_on_a_cosine_from_initial_to_final():
    rates = [learning_rate(step, 101, 1e-3, 1e-5) for step in range(101)]
    assert rates[0] == pytest.approx(1e-3) and rates[-1] == pytest.approx(1e-5)
    assert rates[50] == pytest.approx(0.5 * (1e-3 + 1e-5))
    assert all(a > b for a, b in zip(rates, rates[1:]))
    assert learning_rate(7, 100, 1e-3, 1e-3) == pytest.approx(1e-3)  # final = initial: constant


def test_training_refuses_validation_data_of_other_physics(tmp_path, capsys):
    """Validation data may use more paths per point (less noise), not another albedo or fewer levels."""
    generate(tmp_path / "train", "train", 1, TINY)
    generate(tmp_path / "precise", "validation", 1, dataclasses.replace(TINY, paths_per_point=64))
    generate(tmp_path / "other", "validation", 1, dataclasses.replace(TINY, albedo=0.9))
    train = ["train", str(tmp_path / "train"), "--levels", "3", "--width", "4", "--epochs", "1", "--batch", "8"]
    assert main([*train[:2], str(tmp_path / "precise"), str(tmp_path / "a"), *train[2:]]) == 0
    assert main([*train[:2], str(tmp_path / "other"), str(tmp_path / "b"), *train[2:]]) == 2
    error = capsys.readouterr().err
    assert "different albedo" in error and "0.9" in error
    assert not (tmp_path / "b" / "model.safetensors").exists()
    generate(tmp_path / "shallow", "validation", 1, dataclasses.replace(TINY, levels=2))
    assert main([*train[:2], str(tmp_path / "shallow"), str(tmp_path / "c"), *train[2:]]) == 2
    assert "validation data has 2 descriptor levels, --levels is 3" in capsys.readouterr().err


@pytest.mark.train
def test_the_documented_training_command_builds_installable_models(tmp_path):
    """samples/train_models.sh (`make models`) end to end, with tiny data and networks."""
    repo = Path(__file__).resolve().parents[2]
    env = {**os.environ, "RPNN": str(Path(sys.executable).with_name("rpnn")), "WORK": str(tmp_path / "work"),
           "INSTALL": str(tmp_path / "models"), "SHARDS": "2", "VALIDATION_SHARDS": "1", "POINTS": "16",
           "VALIDATION_POINTS": "8", "TRAIN_PATHS": "8", "VALIDATION_PATHS": "16", "DATAGEN_ARGS": "--resolution 24",
           "TRAIN_ARGS": "--batch 8", "LADDER": "2:8:1 3:4:2 2:4:1",  # three models, two at a time
           "PRESET": "legacy"}
    run = subprocess.run(["bash", str(repo / "samples/train_models.sh")], env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    for name, levels, width in (("rpnn-k2-w8", 2, 8), ("rpnn-k3-w4", 3, 4), ("rpnn-k2-w4", 2, 4)):
        model = load_model(tmp_path / "models" / f"{name}.safetensors")
        assert (model.network.config.levels, model.network.config.width) == (levels, width)
        assert model.info["loss"] == "log"  # the legacy recipe, as its models were made
        assert "validation" in (tmp_path / "models" / f"{name}.train.log").read_text()
    installed_datagen = json.loads((tmp_path / "models" / "datagen.json").read_text())
    assert (installed_datagen["resolution"], installed_datagen["paths_per_point"],
            installed_datagen["points_per_shard"]) == (24, 8, 16)
    validation_datagen = json.loads((tmp_path / "work/data/validation/datagen.json").read_text())
    assert (validation_datagen["paths_per_point"], validation_datagen["points_per_shard"]) == (16, 8)
    # A failing `rpnn train` stops the script before anything is installed, though its
    # output goes through a pipe and an older model sits in WORK: here the trainer
    # refuses to resume a checkpoint with other settings.
    installed = (tmp_path / "models" / "rpnn-k2-w8.safetensors").read_bytes()
    env["TRAIN_ARGS"] = "--batch 4"
    run = subprocess.run(["bash", str(repo / "samples/train_models.sh")], env=env, capture_output=True, text=True)
    assert run.returncode != 0 and "other settings" in run.stderr
    assert (tmp_path / "models" / "rpnn-k2-w8.safetensors").read_bytes() == installed


def test_worker_processes_write_the_same_shards_and_resume(tmp_path):
    """--jobs: shards made in spawned one-thread workers equal the one-process ones byte
    for byte, and a rerun writes only the missing shards, leaving the others' files."""
    assert generate(tmp_path / "one", "train", 5, TINY) == 5
    assert generate(tmp_path / "jobs", "train", 2, TINY, jobs=2) == 2
    kept = shard_path(tmp_path / "jobs", 0).stat()
    reported = []
    assert generate(tmp_path / "jobs", "train", 5, TINY, lambda done, total: reported.append((done, total)),
                    jobs=2) == 3
    assert reported == [(2, 5), (3, 5), (4, 5), (5, 5)]
    after = shard_path(tmp_path / "jobs", 0).stat()
    assert (after.st_ino, after.st_mtime_ns) == (kept.st_ino, kept.st_mtime_ns)
    for index in range(5):
        assert shard_path(tmp_path / "jobs", index).read_bytes() == shard_path(tmp_path / "one", index).read_bytes()
    assert sorted(p.name for p in (tmp_path / "jobs").iterdir()) == ["datagen.json"] + [
        shard_path(tmp_path, i).name for i in range(5)]
    assert generate(tmp_path / "jobs", "train", 5, TINY, jobs=2) == 0  # nothing missing: no workers started


def test_a_failing_worker_names_its_shard(tmp_path):
    """An exception inside a worker's generate_shard ends the run with an error naming the
    shard (here a generator that does not exist, refused only when a shard draws its cloud)."""
    with pytest.raises(RpnnError, match=r"train shard [0-2]: ValueError: unknown cloud generator nowhere") as error:
        generate(tmp_path, "train", 3, dataclasses.replace(TINY, generators=("nowhere",)), jobs=2)
    assert "--jobs 1" in str(error.value)
    assert not list(tmp_path.glob("shard_*")) and not list(tmp_path.glob(".*"))


def test_cli_jobs_needs_a_count_and_no_ray(tmp_path, capsys):
    assert main(["datagen", str(tmp_path), "--jobs", "2", "--ray", "auto"]) == 2
    assert "--jobs 2 and --ray auto together" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["datagen", str(tmp_path), "--jobs", "0"])
    assert "--jobs: must be from 1" in capsys.readouterr().err
    assert not tmp_path.joinpath("datagen.json").exists()


def _spawned_workers(pid: int) -> list[int]:
    """The multiprocessing workers among a process's children (not its resource tracker)."""
    children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    return [int(c) for c in children if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()]


def _start_jobs_datagen(folder: Path) -> subprocess.Popen:
    """`rpnn datagen --jobs 2` on many small shards, once its first shard is written."""
    proc = subprocess.Popen([str(Path(sys.executable).with_name("rpnn")), "datagen", str(folder), "--shards", "200",
                             "--points-per-shard", "48", "--resolution", "24", "--jobs", "2"],
                            stderr=subprocess.PIPE, text=True, start_new_session=True)  # a group of its own
    deadline = time.monotonic() + 300  # kernels compile on the first run after an edit
    while not list(folder.glob("shard_*")):
        assert proc.poll() is None and time.monotonic() < deadline, "no shard was written"
        time.sleep(0.05)
    return proc


def _workers_ended(workers: list[int]) -> bool:
    deadline = time.monotonic() + 5
    while any(Path(f"/proc/{w}").exists() for w in workers):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


@pytest.mark.faults
@pytest.mark.parametrize("ctrl_c", [False, True], ids=["sigterm", "ctrl-c"])
def test_a_cancel_stops_the_workers_and_exits_130(tmp_path, ctrl_c):
    """SIGTERM to the driver, or Ctrl-C (SIGINT to the terminal's whole process group)."""
    proc = _start_jobs_datagen(tmp_path)
    try:
        workers = _spawned_workers(proc.pid)
        assert len(workers) == 2
        sent = time.monotonic()
        if ctrl_c:
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=30)
        seconds = time.monotonic() - sent
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 130 and "rpnn: cancelled" in stderr, stderr
    assert seconds < 2.0, f"datagen took {seconds:.1f} s to end after the signal"
    assert _workers_ended(workers), "a worker outlived the cancel"
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".") or p.suffix == ".tmp"]
    for path in tmp_path.glob("shard_*"):  # every shard that is there is whole
        assert load_file(str(path))["target"].shape == (48,)


@pytest.mark.faults
def test_a_killed_worker_ends_the_run_with_an_error(tmp_path):
    proc = _start_jobs_datagen(tmp_path)
    try:
        os.kill(_spawned_workers(proc.pid)[0], signal.SIGKILL)
        _, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 2, stderr
    assert "a datagen worker process died (killed, or out of memory) while train shards" in stderr
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_a_worker_found_dead_when_the_next_shard_is_queued_is_the_same_error(tmp_path):
    """The race behind a killed worker: another shard finishes first, and the pool is
    found broken when the next one is submitted, not when a result is read."""
    class BrokenPool:
        def submit(self, *args):
            raise BrokenProcessPool("a child process terminated abruptly")

    with pytest.raises(RpnnError, match="a datagen worker process died .* while train shards 7 were"):
        datagen._submit_shard(BrokenPool(), lambda *args: b"", DatagenConfig(), "train", 7, "digest")
