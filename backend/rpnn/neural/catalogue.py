"""The shipped models (package data beside this module) and which one a scene needs."""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..errors import RpnnError
from ..phase import mean_cosine
from ..scene.build import RenderScene
from ..scene.format import SceneFile
from .domain import albedo_within, check_domain, cloud_size_mfp, phase_within, require_one_material
from .model_io import ModelFile, load_model

MODELS = Path(__file__).resolve().parent / "models"
# The default width: the smallest whose shipped models all meet the accuracy targets of
# `rpnn bench rpnn` with one explicit bounce (models/README.md beside this module).
DEFAULT_WIDTH = 64



def levels_needed(size_mfp: float, base_spacing_mfp: float = 0.5) -> int:
    """The fewest levels whose coarsest stencil (8 spacings along the light) spans the
    cloud: 8 * base * 2^(K-1) >= size."""
    return max(1, math.ceil(math.log2(max(size_mfp, 1e-9) / (8.0 * base_spacing_mfp))) + 1)



def shipped_models() -> list[tuple[int, int, Path]]:
    """(levels, width, path) of every shipped model, read from their descriptions."""
    return [(levels, width, path) for levels, width, path, _ in _shipped()]


def _shipped() -> list[tuple[int, int, Path, dict]]:
    found = []
    for path in sorted(MODELS.glob("rpnn-*.safetensors")):
        description = json.loads(path.with_suffix(".json").read_text())
        found.append((description["network"]["levels"], description["network"]["width"], path,
                      description.get("domain", {})))
    return found


def covers(domain: dict, albedo: list[float] | None, g: float | None, mie: bool = False) -> bool:
    """Whether a model's trained domain holds every channel's albedo and the
    Henyey-Greenstein g (None: not asked), or for a Mie phase function (`mie`) its mean
    cosine g, by check_domain's rule."""
    lo, hi = domain.get("albedo", [0.0, 1.0])
    return (albedo is None or albedo_within(albedo, lo, hi)) and \
        (g is None or phase_within(domain, "mie" if mie else "henyey_greenstein", g))


def select_model(size_mfp: float, width: int = DEFAULT_WIDTH, albedo: list[float] | None = None,
                 g: float | None = None, mie: bool = False) -> Path:
    """The shipped model of `width` with the fewest levels that still span the cloud
    (the most levels shipped if none does): model no more than the scene needs. Given
    the scene's albedo and Henyey-Greenstein g, models trained for them come first."""
    shipped = [(levels, path, domain) for levels, w, path, domain in _shipped() if w == width]
    if not shipped:
        raise RpnnError(f"no shipped RPNN model of width {width} in '{MODELS}'",
                        "pass --model with a trained model (rpnn train writes OUT/model.safetensors)")
    covering = sorted((levels, path) for levels, path, domain in shipped if covers(domain, albedo, g, mie))
    candidates = covering or sorted((levels, path) for levels, path, _ in shipped)
    needed = levels_needed(size_mfp)
    for levels, path in candidates:
        if levels >= needed:
            return path
    return candidates[-1][1]



def model_for_scene(model_path: Path | None, scene_file: SceneFile, scene: RenderScene) -> Path:
    """The given model, or the shipped one for the scene's size and its first volume's
    albedo and g."""
    if model_path is not None:
        return Path(model_path)
    spec = scene_file.volumes[0]
    return select_model(cloud_size_mfp(scene), albedo=[float(a) for a in spec.albedo],
                        g=mean_cosine(scene.media[0].phase), mie=spec.phase.type == "mie")


def load_for_scene(model_path: Path | None, scene_file: SceneFile, scene: RenderScene
                   ) -> tuple[ModelFile, Path, list[str]]:
    """The given model, or the shipped one the scene needs; with the domain warnings."""
    require_one_material(scene)
    path = model_for_scene(model_path, scene_file, scene)
    model = load_model(path, device=scene.media[0].values.device)
    return model, path, check_domain(model, scene_file, scene)
