"""Data-parallel `rpnn train` under torchrun (gloo on CPUs, NCCL on GPUs).

Every process holds the whole data set and the same network, and draws the same batch
order; each computes the gradient of its slice of every batch, and the slices'
gradients, weighted by their share of the batch, are summed across processes. Each
step is then the single-process step (up to the order of floating-point sums), on the
same learning-rate curve, so checkpoints resume across process counts. Process 0 alone
writes and prints."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import torch
import torch.distributed as dist

from ..errors import RpnnError


@dataclass(frozen=True)
class Processes:
    """This process's place among the training processes (one, by default)."""

    rank: int = 0
    size: int = 1
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))

    @property
    def leader(self) -> bool:
        return self.rank == 0

    def slice_of(self, batch: torch.Tensor) -> torch.Tensor:
        """This process's part of a batch of sample indices."""
        return batch if self.size == 1 else torch.tensor_split(batch, self.size)[self.rank]

    def sum_gradients(self, network: torch.nn.Module, share: float) -> None:
        """Replace each process's gradient (of its slice's mean loss) by the whole
        batch's: the sum over processes of gradient x share (slice size / batch size)."""
        if self.size == 1:
            return
        parameters = list(network.parameters())
        flat = torch.cat([(p.grad if p.grad is not None else torch.zeros_like(p)).reshape(-1) for p in parameters])
        flat *= share
        dist.all_reduce(flat)
        offset = 0
        for p in parameters:
            p.grad = flat[offset:offset + p.numel()].view_as(p).clone()
            offset += p.numel()

    def total(self, value: float) -> float:
        """The sum of `value` over the processes."""
        if self.size == 1:
            return value
        tensor = torch.tensor([value], dtype=torch.float64, device=self.device)
        dist.all_reduce(tensor)
        return float(tensor)

    def leader_says(self, decision: bool) -> bool:
        """Process 0's decision, on every process (e.g. whether its time limit is up)."""
        if self.size == 1:
            return decision
        tensor = torch.tensor([int(decision)], device=self.device)
        dist.broadcast(tensor, 0)
        return bool(tensor)

    def check_same(self, value: int, problem: str, fix: str) -> None:
        """Refuse to go on unless every process has the same `value`."""
        if self.size == 1:
            return
        low = torch.tensor([value], device=self.device)
        high = low.clone()
        dist.all_reduce(low, dist.ReduceOp.MIN)
        dist.all_reduce(high, dist.ReduceOp.MAX)
        if int(low) != int(high):
            raise RpnnError(f"{problem} (from {int(low)} to {int(high)} across the processes)", fix)


def join(backend: str | None = None) -> Processes:
    """The processes torchrun started (WORLD_SIZE, RANK, LOCAL_RANK in the environment),
    joined into one group: NCCL on this process's GPU where CUDA is there, else gloo on
    the CPU; `backend` forces one. Without torchrun, one process (on a GPU if there is one)."""
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size == 1:  # a GPU when torch sees one (not verified on CUDA here)
        return Processes(device=torch.device("cuda" if torch.cuda.is_available() else "cpu"))
    rank, local_rank = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    if torch.cuda.is_available():
        device = torch.device("cuda", local_rank % torch.cuda.device_count())
        torch.cuda.set_device(device)
    else:
        device = torch.device("cpu")
    backend = backend or ("nccl" if device.type == "cuda" else "gloo")
    if backend == "nccl" and device.type != "cuda":
        raise RpnnError("--dist-backend nccl needs a CUDA GPU per process, and none is visible",
                        "use gloo on CPUs (the default without CUDA)")
    dist.init_process_group(backend)
    return Processes(rank, size, device)


def leave(processes: Processes) -> None:
    if processes.size > 1 and dist.is_initialized():
        dist.destroy_process_group()
