"""What a model covers: refusals for scenes outside its training domain, warnings for
scenes it renders less well."""

from __future__ import annotations

import math

import numpy as np

from ..errors import RpnnError
from ..scene.build import RenderScene
from ..scene.format import SceneFile
from ..volume.grid import Medium
from .model_io import ModelFile


def cloud_size_mfp(scene: RenderScene) -> float:
    medium = scene.media[0]
    box_lo, box_hi = medium.world_bounds()
    return float(np.max(box_hi - box_lo)) * medium.extinction


def require_one_volume(scene: RenderScene) -> None:
    if len(scene.media) != 1:
        raise RpnnError(f"the scene has {len(scene.media)} volumes; the RPNN renderer supports one",
                        "join the volumes into one grid, or render with --method path_trace")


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


def check_domain(model: ModelFile, scene_file: SceneFile, scene: RenderScene) -> list[str]:
    """Refuse what the model cannot render; return warnings for what it renders less well."""
    warnings = []
    require_one_volume(scene)
    spec = scene_file.volumes[0]
    domain = model.domain
    phase = domain.get("phase", {})
    if spec.phase.type != phase.get("type", "henyey_greenstein") or \
            abs(spec.phase.g - phase.get("g", 0.0)) > phase.get("tolerance", 0.0):
        raise RpnnError(f"volumes[0].phase: the model was trained for Henyey-Greenstein g = {phase.get('g')} "
                        f"(+-{phase.get('tolerance')}), the scene has {spec.phase.type} g = {spec.phase.g}",
                        "set the volume's anisotropy to the model's g, train a model for this phase function, "
                        "or render with --method path_trace")
    lo, hi = domain.get("albedo", [0.0, 1.0])
    if np.any(spec.albedo < lo - 1e-9) or np.any(spec.albedo > hi + 1e-9):
        # Between the trained albedo and a wider range measured with it: a warning naming the deficit.
        tolerated_lo, tolerated_hi = domain.get("albedo_tolerated", [lo, hi])
        if np.any(spec.albedo < tolerated_lo - 1e-9) or np.any(spec.albedo > tolerated_hi + 1e-9):
            raise RpnnError(f"volumes[0].albedo {spec.albedo.tolist()} is outside the model's range [{lo}, {hi}]",
                            "use an albedo in that range, train a model for it, or render with --method path_trace")
        warnings.append(f"volumes[0].albedo {spec.albedo.tolist()} is outside the albedo the model was trained "
                        f"for ([{lo}, {hi}]): {domain['albedo_warning']}")
    size_mfp = cloud_size_mfp(scene)
    size_lo, size_hi = domain.get("cloud_size_mfp", [0.0, math.inf])
    if not size_lo <= size_mfp <= size_hi:
        warnings.append(f"the cloud spans {size_mfp:.0f} mean free paths, outside the {size_lo:.0f}-{size_hi:.0f} "
                        "seen in training: expect larger errors")
    if solid_fraction(scene.media[0]) > SOLID_FRACTION:
        warnings.append("the volume has one density value throughout (a solid shape, e.g. a mesh turned into a "
                        "volume): the RPNN learned from clouds and measured 9x a cloud's error on such a shape "
                        "(rpnn bench chart, box scene); compare with --method path_trace")
    if scene.camera is not None and backlit_suns(scene):
        warnings.append(f"the sun is within {BACKLIT_DEGREES:.0f} degrees of the view axis behind the cloud "
                        "(backlit): RPNN errors measured 3x those of a side-lit cloud (rpnn bench chart, "
                        "backlit scene); compare with --method path_trace")
    if np.max(scene.sky) > 0.0:
        warnings.append("sky light scattered more often inside the cloud than the path-traced orders (once, or "
                        "n + 1 times with --explicit-bounces n) is not predicted by the RPNN (only the sun's): the "
                        "cloud's shadowed side comes out darker than path-traced")
    return warnings
