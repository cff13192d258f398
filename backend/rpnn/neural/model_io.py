"""Model files: weights as safetensors beside a JSON description; never pickle.

`<name>.safetensors` holds the tensors (the network's, and `ood.*`: the training
descriptor distribution for out-of-distribution detection, rpnn.neural.ood, when the
model has one); `<name>.json` holds the format, the
network and descriptor configuration, the domain the model was trained for and
the SHA-256 of the weights file, so a tampered, truncated or mismatched pair is
refused with a clear error before any weight is used.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from ..atomic import atomic_path
from .descriptor import DescriptorConfig
from ..errors import RpnnError
from .network import NetworkConfig, RadiancePredictor
from .ood import DescriptorDistribution

MODEL_FORMAT = "rpnn-model"
MODEL_VERSION = 1


@dataclass
class ModelFile:
    network: RadiancePredictor
    descriptor: DescriptorConfig
    domain: dict = field(default_factory=dict)  # what the model supports, e.g. albedo, phase g
    info: dict = field(default_factory=dict)  # training facts: samples, validation error, command
    distribution: DescriptorDistribution | None = None  # training descriptors, for the OOD fallback


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def save_model(path: Path, model: ModelFile) -> None:
    """Write `path` (.safetensors) and its .json, each atomically."""
    path = Path(path)
    tensors = dict(model.network.state_dict())
    if model.distribution is not None:
        tensors.update(model.distribution.tensors())
    state = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
    # The weights are renamed into place first, then their description.
    with atomic_path(path.with_suffix(".json")) as json_tmp:
        with atomic_path(path) as weights_tmp:
            save_file(state, str(weights_tmp))
            os.chmod(weights_tmp, 0o644)  # safetensors creates its file owner-only; models are shared
            description = {
                "format": MODEL_FORMAT,
                "version": MODEL_VERSION,
                "network": model.network.config.as_dict(),
                "descriptor": {"levels": model.descriptor.levels,
                               "base_spacing_mfp": model.descriptor.base_spacing_mfp},
                "domain": model.domain,
                "info": model.info,
                "weights_sha256": _sha256(weights_tmp),
            }
            json_tmp.write_text(json.dumps(description, indent=2) + "\n")


def load_model(path: Path, device: str | torch.device = "cpu") -> ModelFile:
    path = Path(path)
    json_path = path.with_suffix(".json")
    for p in (path, json_path):
        if not p.is_file():
            raise RpnnError(f"model file '{p}' does not exist", "give the .safetensors path of a trained model "
                                                                 "(its .json must sit beside it)")
    try:
        description = json.loads(json_path.read_text())
    except json.JSONDecodeError as exc:
        raise RpnnError(f"model description '{json_path}' is not valid JSON ({exc.msg})", "re-export the model") from exc
    if description.get("format") != MODEL_FORMAT or description.get("version") != MODEL_VERSION:
        raise RpnnError(f"'{json_path}' is not an {MODEL_FORMAT} version {MODEL_VERSION} description",
                        "use a model trained by this backend version")
    if _sha256(path) != description.get("weights_sha256"):
        raise RpnnError(f"model weights '{path}' do not match their description '{json_path}' (modified, "
                        "truncated or from another model)", "use the .safetensors and .json written together")
    try:
        network_config = NetworkConfig(**description["network"])
        descriptor_config = DescriptorConfig(**description["descriptor"])
    except (KeyError, TypeError) as exc:
        raise RpnnError(f"'{json_path}': bad network or descriptor configuration ({exc})", "re-export the model") from exc
    if network_config.levels != descriptor_config.levels:
        raise RpnnError(f"'{json_path}': the network has {network_config.levels} levels but the descriptor "
                        f"{descriptor_config.levels}", "re-export the model")
    network = RadiancePredictor(network_config)
    try:
        state = load_file(str(path), device="cpu")
        prefix = DescriptorDistribution.PREFIX
        distribution = DescriptorDistribution.from_tensors(state) if prefix + "mean" in state else None
        network.load_state_dict({k: v for k, v in state.items() if not k.startswith(prefix)}, strict=True)
    except Exception as exc:  # safetensors header errors, missing or mis-shaped tensors
        raise RpnnError(f"model weights '{path}' do not fit the network in '{json_path}' ({exc})",
                        "use the .safetensors and .json written together") from exc
    network.to(device).eval()
    if distribution is not None:
        distribution = distribution.to(device)
    return ModelFile(network, descriptor_config, description.get("domain", {}), description.get("info", {}),
                     distribution)
