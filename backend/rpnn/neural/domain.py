"""What a model covers: refusals for scenes outside its training domain, warnings for
scenes it renders less well."""

from __future__ import annotations

import math

import numpy as np

from ..errors import RpnnError
from ..phase import mean_cosine
from ..scene.build import RenderScene
from ..scene.format import SceneFile
from ..volume.grid import Medium
from .model_io import ModelFile


def cloud_size_mfp(scene: RenderScene) -> float:
    """The largest extent of a volume's box in mean free paths at grid value 1, over the
    scene's volumes (each training cloud is one volume)."""
    sizes = []
    for medium in scene.media:
        box_lo, box_hi = medium.world_bounds()
        sizes.append(float(np.max(box_hi - box_lo)) * medium.extinction)
    return max(sizes)


def _material(medium: Medium) -> str:
    g1, g2, _, w = medium.phase  # rpnn.phase's row: a Henyey-Greenstein lobe when w = 0
    phase = f"Henyey-Greenstein g = {g1:.4g}" if w == 0.0 else f"Mie fit (g = {g1:.4g}, {g2:.4g}; weight {w:.3g})"
    return f"albedo {np.round(medium.albedo, 4).tolist()}, {phase}"


def require_one_material(scene: RenderScene) -> None:
    """Refuse volumes of different materials (albedo, phase function): the network
    predicts light scattered in one material. Volumes of one material may overlap and
    differ in density; the descriptor reads their summed extinction."""
    if not scene.media:
        raise RpnnError("the scene has no volume", "add a volume object to render with the RPNN")
    first = scene.media[0]
    for other in scene.media[1:]:
        if not (np.allclose(other.albedo, first.albedo, rtol=0.0, atol=1e-6)
                and np.allclose(other.phase, first.phase, rtol=0.0, atol=1e-6)):
            raise RpnnError(f"volumes '{first.name}' ({_material(first)}) and '{other.name}' ({_material(other)}) "
                            "have different materials; the RPNN renders volumes of one material only",
                            "give every volume the same Color and Anisotropy (or phase function), or render "
                            "with --method path_trace")


# Training clouds have 40-89% of their nonzero voxels at the grid's maximum (the
# flat-topped interior); a solid shape has all of them there.
SOLID_FRACTION = 0.98


def solid_fraction(medium: Medium) -> float:
    """Fraction of the nonzero voxels at (within 0.1% of) the grid's maximum."""
    values = medium.values
    nonzero = values[values > 0]
    if nonzero.numel() == 0:
        return 0.0
    return float((nonzero >= 0.999 * nonzero.max()).float().mean())


BACKLIT_DEGREES = 45.0


def backlit_suns(scene: RenderScene) -> list[int]:
    """Indices of suns within BACKLIT_DEGREES of the camera's view axis (the camera
    looks along its local -Z), i.e. shining from behind the cloud toward the camera."""
    forward = -np.asarray(scene.camera.camera_to_world, dtype=np.float64)[:3, 2]
    forward /= np.linalg.norm(forward)
    cos_limit = math.cos(math.radians(BACKLIT_DEGREES))
    return [i for i, sun in enumerate(scene.suns) if float(np.dot(forward, sun[0:3])) > cos_limit]


# Slack on the domain's bounds: a bound and the scene's value reached by other float64
# arithmetic (1 - 0.001 against 0.999, say) still compare as equal.
DOMAIN_SLACK = 1e-9


def albedo_within(albedo, lo: float, hi: float) -> bool:
    """Whether every channel of `albedo` lies in [lo, hi] (with DOMAIN_SLACK): the one rule
    for check_domain and the catalogue's choice."""
    albedo = np.asarray(albedo, dtype=np.float64)
    return bool(np.all(albedo >= lo - DOMAIN_SLACK) and np.all(albedo <= hi + DOMAIN_SLACK))


def phase_within(domain: dict, phase_type: str, g: float) -> bool:
    """Whether the model's domain holds the phase function `phase_type` with mean cosine g
    (with DOMAIN_SLACK): the one rule for check_domain and the catalogue's choice. A Mie
    fit counts as Henyey-Greenstein of its mean cosine where the domain records Mie as
    measured (`phase.mie`)."""
    phase = domain.get("phase", {})
    trained = phase.get("type", "henyey_greenstein")
    accepted = phase_type == trained or (phase_type == "mie" and "mie" in phase)
    return accepted and abs(g - phase.get("g", 0.0)) <= phase.get("tolerance", 0.0) + DOMAIN_SLACK


def check_domain(model: ModelFile, scene_file: SceneFile, scene: RenderScene) -> list[str]:
    """Refuse what the model cannot render; return warnings for what it renders less well."""
    warnings = []
    require_one_material(scene)
    spec = scene_file.volumes[0]  # every volume has its material
    domain = model.domain
    phase = domain.get("phase", {})
    g = mean_cosine(scene.media[0].phase)
    mie = spec.phase.type == "mie"
    if not phase_within(domain, spec.phase.type, g):
        scene_phase = (f"Mie of {spec.phase.diameter_um:g} um droplets (mean cosine {g:.3f})" if mie
                       else f"{spec.phase.type} g = {spec.phase.g}")
        not_mie = ", not Mie" if mie and "mie" not in phase else ""
        raise RpnnError(f"volumes[0].phase: the model was trained for Henyey-Greenstein g = {phase.get('g')} "
                        f"(+-{phase.get('tolerance')}){not_mie}, the scene has {scene_phase}",
                        "set the volume's anisotropy to the model's g, train a model for this phase function, "
                        "or render with --method path_trace")
    if mie and "mie" in phase:
        warnings.append(f"volumes[0].phase: Mie of {spec.phase.diameter_um:g} um droplets is read by the network as "
                        f"Henyey-Greenstein g = {g:.3f} (its mean cosine); {phase['mie']}")
    lo, hi = domain.get("albedo", [0.0, 1.0])
    if not albedo_within(spec.albedo, lo, hi):
        # Between the trained albedo and a wider range measured with it: a warning naming the deficit.
        tolerated_lo, tolerated_hi = domain.get("albedo_tolerated", [lo, hi])
        if not albedo_within(spec.albedo, tolerated_lo, tolerated_hi):
            raise RpnnError(f"volumes[0].albedo {spec.albedo.tolist()} is outside the model's range [{lo}, {hi}]",
                            "use an albedo in that range, train a model for it, or render with --method path_trace")
        warnings.append(f"volumes[0].albedo {spec.albedo.tolist()} is outside the albedo the model was trained "
                        f"for ([{lo}, {hi}]): {domain['albedo_warning']}")
    if "warning" in domain:
        warnings.append(f"the model's measured weakness: {domain['warning']}")
    size_mfp = cloud_size_mfp(scene)
    size_lo, size_hi = domain.get("cloud_size_mfp", [0.0, math.inf])
    if not size_lo <= size_mfp <= size_hi:
        warnings.append(f"the cloud spans {size_mfp:.0f} mean free paths, outside the {size_lo:.0f}-{size_hi:.0f} "
                        "seen in training: expect larger errors")
    if max(solid_fraction(medium) for medium in scene.media) > SOLID_FRACTION:
        warnings.append("a volume has one density value throughout (a solid shape, e.g. a mesh turned into a "
                        "volume): the RPNN learned from clouds and measured 9x a cloud's error on such a shape "
                        "(rpnn bench chart, box scene); compare with --method path_trace")
    if scene.camera is not None and backlit_suns(scene):
        warnings.append(f"the sun is within {BACKLIT_DEGREES:.0f} degrees of the view axis behind the cloud "
                        "(backlit): RPNN errors measured 3x those of a side-lit cloud (rpnn bench chart, "
                        "backlit scene); compare with --method path_trace")
    return warnings
