"""`rpnn train` as 2 data-parallel gloo processes under torchrun: the single process's
loss curve, resumable."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from rpnn.cli import main
from rpnn.cluster.distributed import Processes
from rpnn.neural.datagen import DatagenConfig, generate

TINY = DatagenConfig(points_per_shard=16, paths_per_point=32, resolution=24, levels=3)
# 32 samples in batches of 7: slices of 4 and 3 samples, and a last batch of 4 (2 and 2)
TRAIN = ["--levels", "3", "--width", "8", "--epochs", "3", "--batch", "7"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _torchrun(data: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "GLOO_SOCKET_IFNAME": "lo", "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "1", "--nproc-per-node", "2",
               "--master-addr", "127.0.0.1", "--master-port", str(_free_port()), "-m", "rpnn.cli",
               "train", str(data / "train"), str(data / "val"), str(out), *TRAIN, *extra]
    run = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    return run


def _history(out: Path) -> list[dict]:
    return json.loads((out / "checkpoint.json").read_text())["history"]


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("data")
    generate(folder / "train", "train", 2, TINY)
    generate(folder / "val", "validation", 1, TINY)
    return folder


@pytest.mark.process
def test_two_gloo_processes_follow_the_single_process_loss_curve_and_resume(data, tmp_path):
    single = tmp_path / "single"
    assert main(["train", str(data / "train"), str(data / "val"), str(single), *TRAIN]) == 0
    # Stopped after its first epoch (--minutes 0), then resumed from the checkpoint.
    parallel = tmp_path / "parallel"
    run = _torchrun(data, parallel, "--minutes", "0")
    assert run.stdout.count("epoch    1") == 1  # only process 0 prints (and writes)
    assert [h["epoch"] for h in _history(parallel)] == [1]
    assert "resuming after epoch 1" in _torchrun(data, parallel).stdout
    for one, two in zip(_history(single), _history(parallel), strict=True):
        assert two["train_loss"] == pytest.approx(one["train_loss"], rel=1e-5)
        assert two["validation_loss"] == pytest.approx(one["validation_loss"], rel=1e-5)
    final_single = load_file(str(single / "checkpoint.safetensors"))
    final_parallel = load_file(str(parallel / "checkpoint.safetensors"))
    for name, value in final_single.items():
        torch.testing.assert_close(final_parallel[name], value, rtol=1e-4, atol=1e-6)
    assert (parallel / "model.safetensors").is_file() and (parallel / "loss.png").is_file()


def test_one_process_keeps_the_whole_batch_and_its_gradients():
    """The default (no torchrun): nothing is split, summed or communicated."""
    alone = Processes()
    batch = torch.arange(7)
    assert alone.leader and alone.slice_of(batch) is batch
    network = torch.nn.Linear(2, 1)
    network(torch.ones(3, 2)).sum().backward()
    gradient = network.weight.grad
    alone.sum_gradients(network, 0.5)
    assert network.weight.grad is gradient and alone.total(2.5) == 2.5 and alone.leader_says(True)
