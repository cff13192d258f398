"""`rpnn train`: Adam on the log loss or the Gamma deviance over datagen shards, a cosine
learning-rate decay; resumable from atomic per-epoch checkpoints; safetensors only. The
validation loss is printed beside its noise floor, the loss exact L_i would get on the noisy
targets, and beside the mean prediction over the mean target (docs/rpnn.md, "Network and training").
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from ..atomic import atomic_path
from ..cluster.distributed import Processes, join, leave
from ..process import set_threads
from .datagen import load_shards
from .descriptor import DescriptorConfig
from ..errors import RpnnError
from .model_io import ModelFile, save_model
from .network import CONDITIONED, GAMMA_ONLY, LOSSES, NetworkConfig, RadiancePredictor
from .ood import DescriptorDistribution, fit_distribution


# Settings that change what L_i or the descriptor means (min_albedo: whether the albedo
# and g are inputs); the path and point counts and the cloud distribution only change
# how noisy or varied the samples are.
TARGET_DEFINING_SETTINGS = ("albedo", "phase_g", "max_bounces", "base_spacing_mfp", "min_albedo")


class Samples:
    """Training samples of loaded shards: one per point, or for conditioned data one per
    point and colour channel (the channels share the point's descriptor and g)."""

    def __init__(self, data: dict) -> None:
        self.data = data
        self.conditioned = "albedo" in data
        self.channels = data["target"].shape[1] if self.conditioned else 1
        self.count = len(data["target"]) * self.channels

    @property
    def inputs(self) -> tuple[str, ...]:
        return CONDITIONED if self.conditioned else GAMMA_ONLY

    def __len__(self) -> int:
        return self.count

    def batch(self, index: torch.Tensor, device: torch.device | str = "cpu"
              ) -> tuple[tuple[torch.Tensor, ...], torch.Tensor]:
        """The network's arguments and the targets of samples `index`, on `device`."""
        point, channel = index // self.channels, index % self.channels
        data = self.data
        arguments = (data["densities"][point].float(), data["gamma"][point])
        target = data["target"][point]
        if self.conditioned:
            arguments += (data["albedo"][point, channel], data["g"][point])
            target = data["target"][point, channel]
        return tuple(a.to(device) for a in arguments), target.to(device)

    def flat(self, key: str) -> torch.Tensor:
        return self.data[key].reshape(-1)


def _atomic_save_tensors(tensors: dict, path: Path) -> None:
    with atomic_path(path) as tmp:
        save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, str(tmp))


def _atomic_write_json(data: dict, path: Path) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2) + "\n")


def _optimizer_tensors(optimizer: torch.optim.Optimizer) -> tuple[dict, list]:
    state = optimizer.state_dict()
    tensors = {f"adam.{index}.{name}": value if torch.is_tensor(value) else torch.tensor(value)
               for index, entry in state["state"].items() for name, value in entry.items()}
    return tensors, state["param_groups"]


def _restore_optimizer(optimizer: torch.optim.Optimizer, tensors: dict, param_groups: list) -> None:
    state: dict[int, dict] = {}
    for key, value in tensors.items():
        _, index, name = key.split(".", 2)
        state.setdefault(int(index), {})[name] = value
    optimizer.load_state_dict({"state": state, "param_groups": param_groups})


def noise_floor(target: torch.Tensor, half_width: torch.Tensor) -> float:
    """Expected log loss of the exact L_i against these noisy targets (delta method)."""
    sigma = half_width / 1.959964
    return float(torch.mean((sigma / (1.0 + target)) ** 2))


def learning_rate(step: int, total_steps: int, initial: float, final: float) -> float:
    """Cosine decay from `initial` at the first step (0) to `final` at the last
    (total_steps - 1); a single step gets `initial`."""
    progress = min(step / max(total_steps - 1, 1), 1.0)
    return final + 0.5 * (initial - final) * (1.0 + math.cos(math.pi * progress))


def _evaluate(network: RadiancePredictor, samples: Samples, batch: int, device: torch.device,
              loss: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]) -> tuple[float, float]:
    """The mean loss over `samples` and the sum of predictions over the sum of targets
    (a loss can be small and still bias every pixel: this ratio shows it)."""
    network.eval()
    total = predicted = observed = 0.0
    with torch.no_grad():
        for start in range(0, len(samples), batch):
            index = torch.arange(start, min(start + batch, len(samples)))
            arguments, target = samples.batch(index, device)
            output = network(*arguments)
            total += float(loss(output, target)) * len(index)
            predicted += float(torch.expm1(output).clamp_min(0.0).double().sum())
            observed += float(target.double().sum())
    network.train()
    return total / len(samples), predicted / observed


def plot_loss(history: list[dict], floor: float, path: Path, loss_name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    epochs = [h["epoch"] for h in history]
    ax.semilogy(epochs, [h["train_loss"] for h in history], label="training")
    ax.semilogy(epochs, [h["validation_loss"] for h in history], label="validation")
    ax.axhline(floor, color="gray", linestyle="--", label="validation noise floor")
    ax.set_xlabel("epoch")
    ax.set_ylabel(f"{loss_name} loss")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def fit_ood(data: dict, validation: dict) -> tuple[DescriptorDistribution, dict]:
    """The training descriptors' distribution (rpnn.neural.ood) and how often it flags the
    validation clouds' descriptors (in distribution by construction)."""
    distribution = fit_distribution(data["densities"])
    flagged = float(distribution.outside(validation["densities"].float()).float().mean())
    return distribution, {"components": len(distribution.variance), "threshold": float(distribution.threshold),
                          "validation_flagged_fraction": flagged}


def trained_domain(datagen: dict) -> dict:
    """The albedo and phase ranges the data covers, exactly: a model claims no more
    (a measured range that is wider is added to the record by hand, with its numbers)."""
    if datagen.get("min_albedo") is None:
        return {"albedo": [datagen["albedo"], datagen["albedo"]],
                "phase": {"type": "henyey_greenstein", "g": datagen["phase_g"], "tolerance": 0.0}}
    g_low, g_high = datagen["phase_g_range"]
    return {"albedo": [datagen["min_albedo"], 1.0],
            "phase": {"type": "henyey_greenstein", "g": 0.5 * (g_low + g_high), "tolerance": 0.5 * (g_high - g_low)}}


def _save_final(out: Path, network: RadiancePredictor, args: argparse.Namespace, datagen: dict, settings: dict,
                record: dict, samples: int, validation_samples: int, floor: float,
                ood: tuple[DescriptorDistribution, dict]) -> None:
    domain = {**trained_domain(datagen), "cloud_size_mfp": datagen["cloud_size_mfp"],
              "max_bounces": datagen["max_bounces"],
              "sky": "not trained on: a sky's multiply scattered light is predicted as sampled directional lights "
                     "(docs/sky.md)"}
    info = {"training_samples": samples, "validation_samples": validation_samples, "epoch": record["epoch"],
            "training_seconds": record["seconds"], "loss": args.loss, "validation_loss": record["validation_loss"],
            "validation_mean_ratio": record["validation_mean_ratio"],
            "validation_noise_floor": floor, "settings": settings, "datagen": datagen,
            "command": "rpnn " + " ".join(sys.argv[1:]), "ood": ood[1]}
    save_model(out / "model.safetensors",
               ModelFile(network, DescriptorConfig(args.levels, datagen["base_spacing_mfp"]), domain, info, ood[0]))


def _silent(*args: object, **kwargs: object) -> None:
    """print() for the processes other than the first of a distributed training."""


def calibrate_command(args: argparse.Namespace) -> None:
    """Fit (or refit) a trained model's out-of-distribution detector on its data."""
    from .model_io import load_model

    model = load_model(args.model)
    levels = model.descriptor.levels
    try:
        data = load_shards(args.data, levels)
        validation = load_shards(args.validation, levels)
    except FileNotFoundError as exc:
        raise RpnnError(str(exc), "pass the model's training and validation shard folders") from exc
    if data["densities"].shape[1] < levels:
        raise RpnnError(f"the data has {data['densities'].shape[1]} descriptor levels, the model {levels}",
                        "pass the data the model was trained on")
    model.distribution, model.info["ood"] = fit_ood(data, validation)
    save_model(args.model, model)
    print(json.dumps({"model": str(args.model), **model.info["ood"]}), flush=True)


def train_command(args: argparse.Namespace) -> None:
    """Train in this process, or as one of the data-parallel processes torchrun started
    (rpnn.cluster.distributed)."""
    set_threads(args.threads)
    processes = join(args.dist_backend)
    try:
        _train(args, processes)
    finally:
        leave(processes)


def _train(args: argparse.Namespace, processes: Processes) -> None:
    say = print if processes.leader else _silent
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        data = Samples(load_shards(args.data, args.levels))
        validation = Samples(load_shards(args.validation, args.levels))
        datagen = json.loads((Path(args.data) / "datagen.json").read_text())
        validation_datagen = json.loads((Path(args.validation) / "datagen.json").read_text())
    except FileNotFoundError as exc:
        raise RpnnError(str(exc), "generate data with `rpnn datagen` first") from exc
    differing = [key for key in TARGET_DEFINING_SETTINGS if datagen.get(key) != validation_datagen.get(key)]
    if differing:
        training_values = {k: datagen.get(k) for k in differing}
        validation_values = {k: validation_datagen.get(k) for k in differing}
        raise RpnnError(f"the training and validation data were made with different {', '.join(differing)}: "
                        f"{training_values} vs {validation_values}",
                        f"generate both with the same {', '.join(differing)} (path and point counts and the "
                        "cloud sizes may differ)")
    for name, split in (("training", data.data), ("validation", validation.data)):
        if split["densities"].shape[1] < args.levels:
            raise RpnnError(f"the {name} data has {split['densities'].shape[1]} descriptor levels, "
                            f"--levels is {args.levels}", "train with fewer levels or regenerate the data")
    # The epoch count shapes the learning-rate curve, so a resumed run must keep it.
    settings = {"levels": args.levels, "width": args.width, "batch": args.batch, "epochs": args.epochs,
                "learning_rate": args.learning_rate, "final_learning_rate": args.final_learning_rate,
                "seed": args.seed, "loss": args.loss, "data": str(args.data), "validation": str(args.validation)}
    loss_function, floor_factor = LOSSES[args.loss]
    torch.manual_seed(args.seed)
    network = RadiancePredictor(NetworkConfig(args.levels, args.width, data.inputs)).to(processes.device)
    optimizer = torch.optim.Adam(network.parameters(), lr=args.learning_rate)
    checkpoint = out / "checkpoint.json"
    history: list[dict] = []
    if checkpoint.exists():
        saved = json.loads(checkpoint.read_text())
        # checkpoints from before --seed and --loss used seed 0 and the log loss
        if {"seed": 0, "loss": "log", **saved["settings"]} != settings:
            raise RpnnError(f"'{out}' holds a checkpoint trained with other settings: {saved['settings']}",
                            "resume with the same settings, or train into a new folder")
        tensors = load_file(str(out / "checkpoint.safetensors"))
        network.load_state_dict({k[len("net."):]: v for k, v in tensors.items() if k.startswith("net.")})
        _restore_optimizer(optimizer, {k: v for k, v in tensors.items() if k.startswith("adam.")},
                           saved["param_groups"])
        history = saved["history"]
        say(f"resuming after epoch {history[-1]['epoch'] if history else 0}", flush=True)
    processes.check_same(len(history), f"the processes found different checkpoints in '{out}'",
                         "give every process the same output folder (shared storage)")
    floor = floor_factor * noise_floor(validation.flat("target"), validation.flat("half_width"))
    ood = fit_ood(data.data, validation.data) if processes.leader else None
    n = len(data)
    say(f"{n} training and {len(validation)} validation samples (inputs {', '.join(data.inputs)}); network "
        f"{args.levels} levels x {args.width} wide, {sum(p.numel() for p in network.parameters())} weights; "
        f"{args.loss} loss, validation noise floor {floor:.4g}", flush=True)
    started = time.perf_counter()
    elapsed_before = history[-1]["seconds"] if history else 0.0
    steps_per_epoch = math.ceil(n / args.batch)
    for epoch in range(len(history) + 1, args.epochs + 1):
        order = torch.randperm(n, generator=torch.Generator().manual_seed(epoch + 100_000 * args.seed))
        running = 0.0
        for step, start in enumerate(range(0, n, args.batch), start=(epoch - 1) * steps_per_epoch):
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(step, args.epochs * steps_per_epoch, args.learning_rate,
                                            args.final_learning_rate)
            whole = order[start:start + args.batch]
            batch = processes.slice_of(whole)
            optimizer.zero_grad(set_to_none=True)
            if len(batch):
                arguments, target = data.batch(batch, processes.device)
                loss = loss_function(network(*arguments), target)
                loss.backward()
                running += float(loss.detach()) * len(batch)
            processes.sum_gradients(network, len(batch) / len(whole))
            optimizer.step()
        running = processes.total(running)
        seconds = elapsed_before + time.perf_counter() - started
        validation_loss, mean_ratio = _evaluate(network, validation, 4 * args.batch, processes.device,
                                                loss_function)
        record = {"epoch": epoch, "train_loss": running / n, "validation_loss": validation_loss,
                  "validation_mean_ratio": mean_ratio, "seconds": seconds}
        history.append(record)
        best = min(history, key=lambda h: h["validation_loss"])
        if processes.leader:
            tensors = {f"net.{k}": v for k, v in network.state_dict().items()}
            adam, groups = _optimizer_tensors(optimizer)
            tensors.update(adam)
            _atomic_save_tensors(tensors, out / "checkpoint.safetensors")
            _atomic_write_json({"settings": settings, "history": history, "param_groups": groups}, checkpoint)
            if best is record:  # keep the model of the best validation loss, not the last (overfitted) one
                _save_final(out, network, args, datagen, settings, record, n, len(validation), floor, ood)
        say(f"epoch {epoch:4d}  train {record['train_loss']:.5g}  validation {record['validation_loss']:.5g}  "
            f"mean ratio {mean_ratio:.4f}  ({seconds / 60:.1f} min){'  *best' if best is record else ''}", flush=True)
        if processes.leader_says(args.minutes is not None and (time.perf_counter() - started) / 60 >= args.minutes):
            say(f"stopping after {args.minutes} minutes; run again to resume", flush=True)
            break
    if not processes.leader:
        return
    best = min(history, key=lambda h: h["validation_loss"])
    plot_loss(history, floor, out / "loss.png", args.loss)
    print(json.dumps({"model": str(out / "model.safetensors"), "validation_loss": best["validation_loss"],
                      "noise_floor": floor}), flush=True)
