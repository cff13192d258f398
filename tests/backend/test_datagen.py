"""Training data: shards are deterministic, resumable, and hold what the trainer needs."""

import json

import numpy as np
import pytest
import torch

from rpnn.cli import main
from rpnn.datagen import DatagenConfig, generate, generate_shard, load_shards, shard_path
from rpnn.model_io import load_model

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


def test_confidence_target_spends_more_paths_where_needed(tmp_path):
    config = DatagenConfig(points_per_shard=8, paths_per_point=256, resolution=24, levels=2, relative_ci=0.3)
    shard = generate_shard(config, "train", 1)
    relative = shard["half_width"] / shard["target"].clamp_min(1e-12)
    fixed = generate_shard(DatagenConfig(points_per_shard=8, paths_per_point=32, resolution=24, levels=2),
                           "train", 1)
    assert relative.median() < (fixed["half_width"] / fixed["target"].clamp_min(1e-12)).median()


def test_cli_datagen_then_train(tmp_path, capsys):
    common = ["--points-per-shard", "16", "--paths-per-point", "16", "--resolution", "24"]
    assert main(["datagen", str(tmp_path / "train"), "--shards", "2", *common]) == 0
    assert main(["datagen", str(tmp_path / "val"), "--split", "validation", "--shards", "1", *common]) == 0
    out = tmp_path / "model"
    assert main(["train", str(tmp_path / "train"), str(tmp_path / "val"), str(out), "--levels", "3",
                 "--width", "8", "--epochs", "2", "--batch", "8"]) == 0
    history = json.loads((out / "checkpoint.json").read_text())["history"]
    assert [h["epoch"] for h in history] == [1, 2]
    assert (out / "model.safetensors").is_file() and (out / "loss.png").read_bytes()[:4] == b"\x89PNG"
    # Resuming continues from the checkpoint instead of starting over.
    assert main(["train", str(tmp_path / "train"), str(tmp_path / "val"), str(out), "--levels", "3",
                 "--width", "8", "--epochs", "3", "--batch", "8"]) == 0
    history = json.loads((out / "checkpoint.json").read_text())["history"]
    assert [h["epoch"] for h in history] == [1, 2, 3]
    assert "resuming after epoch 2" in capsys.readouterr().out
    # Training fits the out-of-distribution detector; `rpnn calibrate` refits it in place.
    model = load_model(out / "model.safetensors")
    assert model.distribution is not None and model.info["ood"]["components"] >= 1
    assert main(["calibrate", str(out / "model.safetensors"), str(tmp_path / "train"), str(tmp_path / "val")]) == 0
    assert "validation_flagged_fraction" in json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert load_model(out / "model.safetensors").distribution is not None
