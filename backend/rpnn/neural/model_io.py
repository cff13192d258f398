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

from ..atomic import atomic_path, check_input_file
from .descriptor import DescriptorConfig
from ..errors import RpnnError
from .network import GAMMA_ONLY, KNOWN_INPUTS, NetworkConfig, RadiancePredictor
from .ood import DescriptorDistribution

MODEL_FORMAT = "rpnn-model"
# Version 2 declares the network's scalar inputs (network.inputs); a version 1 file
# has gamma alone and still loads.
MODEL_VERSION = 2
READABLE_VERSIONS = (1, 2)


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


# Bounds of a model description's network sizes: wide enough for any trained model,
# small enough that a hostile description cannot make the network allocate gigabytes.
MAX_LEVELS = 32
MAX_WIDTH = 4096
REEXPORT = "re-export the model (rpnn train writes the .safetensors and its .json together)"


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not a JSON number")


def _read_description(json_path: Path) -> dict:
    check_input_file(json_path, "model description", "give the .safetensors path of a trained model "
                                                      "(its .json must sit beside it)")
    try:
        text = json_path.read_bytes().decode("utf-8")
        description = json.loads(text, parse_constant=_refuse_constant)
    except OSError as exc:
        raise RpnnError(f"cannot read model description '{json_path}' ({exc.strerror})", "check the file") from exc
    except UnicodeDecodeError as exc:
        raise RpnnError(f"model description '{json_path}' is not UTF-8 text (byte {exc.start})", REEXPORT) from exc
    except json.JSONDecodeError as exc:
        raise RpnnError(f"model description '{json_path}' is not valid JSON ({exc.msg})", REEXPORT) from exc
    except ValueError as exc:  # NaN / Infinity
        raise RpnnError(f"model description '{json_path}': {exc}", REEXPORT) from exc
    except RecursionError as exc:
        raise RpnnError(f"model description '{json_path}' is nested too deeply", REEXPORT) from exc
    if not isinstance(description, dict):
        raise RpnnError(f"model description '{json_path}' is not a JSON object", REEXPORT)
    return description


def _integer(section: dict, key: str, low: int, high: int, where: str, json_path: Path) -> int:
    value = section.get(key)
    if not isinstance(value, int) or isinstance(value, bool) or not low <= value <= high:
        raise RpnnError(f"model description '{json_path}': '{where}.{key}' is {value!r}, not a whole number in "
                        f"[{low}, {high}]", REEXPORT)
    return value


def _number(value, low: float, high: float, name: str, json_path: Path) -> float:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not low <= value <= high:
        raise RpnnError(f"model description '{json_path}': '{name}' is {value!r}, not a number in [{low}, {high}]",
                        REEXPORT)
    return float(value)


def _interval(value, low: float, high: float, name: str, json_path: Path) -> None:
    if not isinstance(value, list) or len(value) != 2:
        raise RpnnError(f"model description '{json_path}': '{name}' is {value!r}, not a [low, high] pair", REEXPORT)
    lo, hi = (_number(v, low, high, name, json_path) for v in value)
    if lo > hi:
        raise RpnnError(f"model description '{json_path}': '{name}' is {value!r}, low above high", REEXPORT)


def _section(description: dict, key: str, json_path: Path, default: dict | None = None) -> dict:
    value = description.get(key, default)
    if not isinstance(value, dict):
        raise RpnnError(f"model description '{json_path}': '{key}' is {value!r}, not an object", REEXPORT)
    return value


def _check_description(description: dict, json_path: Path) -> tuple[NetworkConfig, DescriptorConfig]:
    """Every field the renderer reads, by type, finiteness and range."""
    version = description.get("version")
    if description.get("format") != MODEL_FORMAT or type(version) is not int or version not in READABLE_VERSIONS:
        raise RpnnError(f"'{json_path}' is not an {MODEL_FORMAT} version "
                        f"{' or '.join(map(str, READABLE_VERSIONS))} description",
                        "use a model trained by this backend version")
    network, descriptor = _section(description, "network", json_path), _section(description, "descriptor", json_path)
    network_keys = {"levels", "width"} if version == 1 else {"levels", "width", "inputs"}
    for section, name, keys in ((network, "network", network_keys),
                                (descriptor, "descriptor", {"levels", "base_spacing_mfp"})):
        if set(section) != keys:
            raise RpnnError(f"model description '{json_path}': '{name}' has the keys {sorted(section)}, expected "
                            f"{sorted(keys)}", REEXPORT)
    inputs = tuple(network["inputs"]) if version > 1 and isinstance(network["inputs"], list) else GAMMA_ONLY
    if version > 1 and (not isinstance(network["inputs"], list) or inputs not in KNOWN_INPUTS):
        raise RpnnError(f"model description '{json_path}': 'network.inputs' is {network['inputs']!r}, not one of "
                        f"{[list(known) for known in KNOWN_INPUTS]}", REEXPORT)
    network_config = NetworkConfig(_integer(network, "levels", 1, MAX_LEVELS, "network", json_path),
                                   _integer(network, "width", 1, MAX_WIDTH, "network", json_path), inputs)
    descriptor_config = DescriptorConfig(_integer(descriptor, "levels", 1, MAX_LEVELS, "descriptor", json_path),
                                         _number(descriptor.get("base_spacing_mfp"), 1e-6, 1e6,
                                                 "descriptor.base_spacing_mfp", json_path))
    if network_config.levels != descriptor_config.levels:
        raise RpnnError(f"'{json_path}': the network has {network_config.levels} levels but the descriptor "
                        f"{descriptor_config.levels}", REEXPORT)
    domain = _section(description, "domain", json_path, {})
    if "albedo" in domain:
        _interval(domain["albedo"], 0.0, 1.0, "domain.albedo", json_path)
    if "albedo_tolerated" in domain:
        _interval(domain["albedo_tolerated"], 0.0, 1.0, "domain.albedo_tolerated", json_path)
        if "albedo_warning" not in domain:
            raise RpnnError(f"model description '{json_path}': 'domain.albedo_tolerated' needs the text "
                            "'domain.albedo_warning' saying what was measured there", REEXPORT)
        _text(domain, "albedo_warning", "domain.albedo_warning", json_path)
    if "cloud_size_mfp" in domain:
        _interval(domain["cloud_size_mfp"], 0.0, 1e300, "domain.cloud_size_mfp", json_path)
    if "max_bounces" in domain:
        _integer(domain, "max_bounces", 0, 2**31 - 1, "domain", json_path)
    if "phase" in domain:
        phase = _section(domain, "phase", json_path)
        if phase.get("type", "henyey_greenstein") not in ("henyey_greenstein", "mie"):
            raise RpnnError(f"model description '{json_path}': 'domain.phase.type' is {phase.get('type')!r}",
                            REEXPORT)
        _number(phase.get("g", 0.0), -1.0, 1.0, "domain.phase.g", json_path)
        _number(phase.get("tolerance", 0.0), 0.0, 2.0, "domain.phase.tolerance", json_path)
        _text(phase, "mie", "domain.phase.mie", json_path)  # what was measured for Mie read as its mean cosine
    _text(domain, "warning", "domain.warning", json_path)  # a measured weakness inside the domain
    _section(description, "info", json_path, {})
    if not isinstance(description.get("weights_sha256"), str):
        raise RpnnError(f"model description '{json_path}': 'weights_sha256' is missing", REEXPORT)
    return network_config, descriptor_config


def _text(section: dict, key: str, name: str, json_path: Path) -> None:
    if key in section and not (isinstance(section[key], str) and section[key].strip()):
        raise RpnnError(f"model description '{json_path}': '{name}' must be a text saying what was measured",
                        REEXPORT)


def load_model(path: Path, device: str | torch.device = "cpu") -> ModelFile:
    """Load a model pair, refusing a description with a wrong, non-finite or
    out-of-range field and weights that are not finite."""
    path = check_input_file(Path(path), "model file", "give the .safetensors path of a trained model "
                                                      "(its .json must sit beside it)")
    json_path = path.with_suffix(".json")
    description = _read_description(json_path)
    network_config, descriptor_config = _check_description(description, json_path)
    if _sha256(path) != description["weights_sha256"]:
        raise RpnnError(f"model weights '{path}' do not match their description '{json_path}' (modified, "
                        "truncated or from another model)", "use the .safetensors and .json written together")
    network = RadiancePredictor(network_config)
    try:
        state = load_file(str(path), device="cpu")
        prefix = DescriptorDistribution.PREFIX
        distribution = DescriptorDistribution.from_tensors(state) if prefix + "mean" in state else None
        network.load_state_dict({k: v for k, v in state.items() if not k.startswith(prefix)}, strict=True)
    except Exception as exc:  # safetensors header errors, missing or mis-shaped tensors
        raise RpnnError(f"model weights '{path}' do not fit the network in '{json_path}' ({exc})",
                        "use the .safetensors and .json written together") from exc
    bad = [name for name, tensor in state.items()
           if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all())]
    if bad:
        raise RpnnError(f"model weights '{path}' hold NaN or infinite values (in {', '.join(bad[:3])}"
                        f"{', ...' if len(bad) > 3 else ''})", "retrain the model: its training diverged")
    network.to(device).eval()
    if distribution is not None:
        distribution = distribution.to(device)
    return ModelFile(network, descriptor_config, domain=description.get("domain", {}),
                     info=description.get("info", {}), distribution=distribution)
