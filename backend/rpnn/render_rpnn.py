"""The RPNN renderer (Kallweit et al. 2017, sec. 6).

The image is albedo x (direct sun + sum over suns of the network's L_i x that sun's
irradiance) at collisions along camera rays (delta tracked; with explicit bounces,
forced where the cloud does not cover a pixel fully, below), plus the sky where they
escape. The two terms are expectations over the same collision distribution, so
they are estimated with different sample counts:

- direct sun + sky: the path tracer's own estimator cut after the first scatter
  vertex (max_bounces = 0: ratio-tracked shadow ray to every sun, and the sky seen
  directly or after one scattering), `direct_samples` per network sample (with
  explicit bounces half as many, with a forced first scattering where the cloud does
  not cover a pixel fully: `plan_direct_samples`).
  These paths cost a few percent of a network query and carry most of the remaining
  noise, so splitting them off makes the image converge much faster per second;
- multiple scattering: per network sample a delta-tracked collision x and the
  network's L_i(x) per sun (L_i is linear in irradiance; each sun gets its own
  descriptor, the stencil pointing toward it) at unit irradiance. In the pixels that
  are traced with a forced first scattering, x is that scattering's point instead,
  weighted by its collision estimate (rpnn.tracing.image.camera_collisions): a query
  wherever the ray meets density, not on the few rays that collide.

With direct_samples = 1 both terms use the same collisions (the same random
streams), exactly the paper's estimator.

Explicit bounces (`explicit_bounces` = n > 0): the network is queried n
phase-sampled, delta-tracked scatterings further along the path (at x_{n+1}, seen
along the ray that reached it, weighted by the albedos on the way and, in forced
pixels, the first collision's weight), and the
path-traced term covers scattering orders 1..n+1 (max_bounces = n). Under a black sky
this estimates the same image (with sky light it adds the sky's orders 2..n+1, which
n = 0 lacks): it only moves the orders the network predicts later along the path,
where its error is averaged over many query points instead of repeated at each
camera-ray collision. The network's bias at thin, rarely trained points (the halo
around a cloud) and at edges then mostly cancels, at the price of the bounce's
noise (measured in docs/rpnn.md, "Explicit bounces"); n = 0 is the paper's.

What a model supports is in its description (`domain`): albedo range, the HG g it
was trained for, the optical cloud sizes seen in training. Outside that range the
renderer refuses (phase, albedo) or warns (cloud size, backlit suns); sky light is
path-traced for the explicit orders (once scattered, n + 1 times with n explicit
bounces) and not predicted beyond them, which the renderer reports when the sky is
not black.

Out-of-distribution fallback: every descriptor is scored against the model's
training-descriptor distribution (rpnn.ood). A sample whose descriptor for any sun
is outside it gets L_i from the path tracer instead (`fallback_paths` paths from the
same collision, all suns and the sky; the estimator shared with the training data),
so those samples are unbiased rather than guessed. The per-pixel fraction of network
samples that fell back is returned with the image (the EXR's `fallback` channel).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .descriptor import compute_descriptor
from .errors import RpnnError
from .model_io import ModelFile, load_model
from .ood import DescriptorDistribution
from .render import Progress, RenderResult
from .scene.build import RenderScene
from .scene.format import SceneFile
from .tracing.inscatter import estimate_inscattered
from .tracing.image import DELTA_TRACKED, FORCED, camera_collisions, render_samples
from .tracing.integrator import scatter_onward
from .volume.grid import Medium

MODELS = Path(__file__).resolve().parents[2] / "samples" / "models"
# Single-scattering samples per network sample: they cost a few percent of a network
# query each, and the direct sun is the RPNN's main remaining noise (measured in
# `rpnn bench chart`).
DIRECT_SAMPLES = 8
# From this many samples per pixel on, `auto` explicit bounces is 1, below it 0: on the
# bench's validation clouds one bounce has the lower FLIP on every cloud from 64 spp on
# and, with k6-w64 (a probe at 128 spp, independent bounce directions), a relMSE within
# 22% of the paper's estimator's (lower at 256; the stratified bounce lowers it by
# another 6-28%), while below 64 spp its extra noise dominates (docs/rpnn.md,
# "Explicit bounces").
AUTO_BOUNCE_SAMPLES = 128
# Path-traced samples per pixel follow where their noise shows (measured on the `rpnn
# bench rpnn` clouds, docs/rpnn.md "Direct samples per pixel" and "Forced first
# scattering"). Where the cloud does not cover a pixel fully (its thin halo, half of
# those frames, and its edges) delta tracking makes the path-traced orders, most of such
# a pixel's light, sparse hits: the noisiest part of the image in FLIP. Those pixels are
# traced with a forced first scattering instead (rpnn.tracing.forced: every ray meeting
# density scatters, weighted by its ratio-tracked collision estimate). On validation
# cloud 0 (one explicit bounce) 4 forced rays in every thin pixel cost 8.8 ms where 32
# delta-tracked ones cost 56 ms, and leave 0.21x their variance; in the edge pixels 4
# forced rays cost 5.3 ms against 8 delta-tracked ones' 9.9 ms at 0.83x the variance (on
# cloud 1 2.7x: one rule for both classes keeps the plan simple). In opaque pixels the
# two are equally efficient and the network's term carries the noise FLIP sees, so they
# keep delta tracking. The forced pixels' network queries are forced too: on cloud 1 10%
# more queries (7142 -> 7889 per sample) for a halo whose FLIP against a reference with
# a converged halo falls 0.025 -> 0.007 (docs/rpnn.md, "Forced network queries and a
# converged halo"). Every pixel gets half `direct_samples` (at least 1). A pilot pass
# classifies the pixels: THIN_PILOT_SAMPLES camera rays each, all collided: opaque, else
# forced. Its rays have sample indices from PILOT_FIRST_SAMPLE on, which no image uses,
# so the classes are independent of the image's samples and every pixel's estimate stays
# unbiased. Only with explicit bounces: the paper's estimator keeps delta tracking and
# one count everywhere (there the network's bias dominates the halo, and its
# measurements are unchanged).
THIN_PILOT_SAMPLES = 16
PILOT_FIRST_SAMPLE = 1 << 40
# The default width: the smallest width whose shipped models all meet the accuracy
# targets in `rpnn bench rpnn` with one explicit bounce, what final renders use (k7-w32
# misses cloud 1's FLIP); k6-w64 is the most accurate by relMSE with either estimator.
# See samples/models/README.md.
DEFAULT_WIDTH = 64


def explicit_bounces_for(samples: int) -> int:
    """The explicit bounces `auto` chooses for a render of `samples` samples per pixel."""
    return 1 if samples >= AUTO_BOUNCE_SAMPLES else 0


def levels_needed(size_mfp: float, base_spacing_mfp: float = 0.5) -> int:
    """The fewest levels whose coarsest stencil (8 spacings along the light) spans the
    cloud: 8 * base * 2^(K-1) >= size."""
    return max(1, math.ceil(math.log2(max(size_mfp, 1e-9) / (8.0 * base_spacing_mfp))) + 1)


def shipped_models() -> list[tuple[int, int, Path]]:
    """(levels, width, path) of every shipped model, read from their descriptions."""
    found = []
    for path in sorted(MODELS.glob("rpnn-*.safetensors")):
        description = json.loads(path.with_suffix(".json").read_text())
        found.append((description["network"]["levels"], description["network"]["width"], path))
    return found


def select_model(size_mfp: float, width: int = DEFAULT_WIDTH) -> Path:
    """The shipped model of `width` with the fewest levels that still span the cloud
    (the most levels shipped if none does): model no more than the scene needs."""
    candidates = sorted((levels, path) for levels, w, path in shipped_models() if w == width)
    if not candidates:
        raise RpnnError(f"no shipped RPNN model of width {width} in '{MODELS}'",
                        "pass --model with a trained model (rpnn train writes OUT/model.safetensors)")
    needed = levels_needed(size_mfp)
    for levels, path in candidates:
        if levels >= needed:
            return path
    return candidates[-1][1]


def cloud_size_mfp(scene: RenderScene) -> float:
    medium = scene.media[0]
    box_lo, box_hi = medium.world_bounds()
    return float(np.max(box_hi - box_lo)) * medium.extinction


def _require_one_volume(scene: RenderScene) -> None:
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
    _require_one_volume(scene)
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
        raise RpnnError(f"volumes[0].albedo {spec.albedo.tolist()} is outside the model's range [{lo}, {hi}]",
                        "use an albedo in that range, train a model for it, or render with --method path_trace")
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


def pilot_collisions(scene: RenderScene, seed: int, pilot_samples: int = THIN_PILOT_SAMPLES) -> np.ndarray:
    """(H, W) int64: how many of each pixel's `pilot_samples` pilot camera rays collided
    (sample indices from PILOT_FIRST_SAMPLE on, independent of every image sample)."""
    camera = scene.camera
    hit = np.zeros((camera.height, camera.width), dtype=np.bool_)
    position = np.zeros((camera.height, camera.width, 3))
    direction = np.zeros_like(position)
    collided = np.zeros(hit.shape, dtype=np.int64)
    none_forced, weight = np.zeros_like(hit), np.zeros(hit.shape)
    args, cam = scene.kernel_arguments(), camera.packed()
    for k in range(pilot_samples):
        camera_collisions(*args, cam, seed, PILOT_FIRST_SAMPLE + k, none_forced, hit, position, direction, weight)
        collided += hit
    return collided


def pixels_to_force(scene: RenderScene, seed: int) -> np.ndarray:
    """(H, W) bool: the pixels where any of the pilot's rays missed the cloud (its halo
    and edges), traced with a forced first scattering by the renderer's plan and by
    `rpnn bench rpnn`'s references."""
    return pilot_collisions(scene, seed) < THIN_PILOT_SAMPLES


@dataclass
class DirectSamplePlan:
    """Path-traced samples per network sample in every pixel, and the pixels (H, W)
    traced with a forced first scattering."""
    count: int
    forced: np.ndarray

    @property
    def estimators(self) -> np.ndarray:
        """The pixels' estimator codes for render_samples."""
        return np.where(self.forced, FORCED, DELTA_TRACKED).astype(np.int8)


def plan_direct_samples(scene: RenderScene, seed: int, direct_samples: int, adaptive: bool = True) -> DirectSamplePlan:
    """Adaptive (and direct_samples > 1; 1 is the paper's estimator, one shared
    collision): half `direct_samples` (at least 1) everywhere, forced where any pilot
    ray missed the cloud; else direct_samples everywhere, delta tracked."""
    if adaptive and direct_samples > 1:
        return DirectSamplePlan(max(1, direct_samples // 2), pixels_to_force(scene, seed))
    return DirectSamplePlan(direct_samples, np.zeros((scene.camera.height, scene.camera.width), dtype=np.bool_))


def render_rpnn(scene: RenderScene, model: ModelFile, samples: int, seed: int, progress: Progress | None = None,
                chunk: int = 8192, fallback_paths: int = 4, direct_samples: int = DIRECT_SAMPLES,
                explicit_bounces: int = 0, adaptive_direct: bool = True) -> RenderResult:
    """RPNN render with `samples` network samples per pixel and `direct_samples` times
    as many path-traced samples of the first `explicit_bounces` + 1 scattering orders
    (see the module docstring; with explicit bounces half as many, some forced, as
    `plan_direct_samples` decides, unless `adaptive_direct` is False); the network
    predicts the rest, queried `explicit_bounces` phase-sampled scatterings after the
    camera ray's collision (0: at the collision, the paper's estimator). `fallback_paths` = 0 turns the out-of-distribution
    fallback off (it is off anyway for a model without a descriptor distribution)."""
    if explicit_bounces < 0:
        raise RpnnError(f"explicit_bounces is {explicit_bounces}", "use 0 (the paper's estimator) or more")
    _require_one_volume(scene)  # the network, the fallback and the forced scattering see one medium
    camera = scene.camera
    h, w = camera.height, camera.width
    medium = scene.media[0]
    args = scene.kernel_arguments()
    values, majorants, rows, _, _ = args
    cam = camera.packed()
    albedo = medium.albedo.astype(np.float64)
    path_traced = np.zeros((h, w, 4))
    predicted_sum = np.zeros((h, w, 3))
    hit = np.zeros((h, w), dtype=np.bool_)
    position = np.zeros((h, w, 3))
    direction = np.zeros((h, w, 3))
    collision_weight = np.zeros((h, w))
    fell_back = np.zeros((h, w))
    network_samples = 0
    started = time.perf_counter()
    plan = plan_direct_samples(scene, seed, direct_samples, adaptive_direct and explicit_bounces > 0)
    distribution = model.distribution if fallback_paths > 0 else None
    max_bounces = int(model.domain.get("max_bounces", 256))
    estimators = plan.estimators
    for s in range(samples):
        # Scattering orders 1..explicit_bounces + 1 and the sky: the path tracer cut there.
        render_samples(*args, cam, seed, s, s + 1, plan.count, estimators, explicit_bounces, path_traced)
        camera_collisions(*args, cam, seed, s, plan.forced, hit, position, direction, collision_weight)
        rows_hit, cols_hit = np.nonzero(hit)  # the same row-major order as position[hit]
        points, views = position[hit], direction[hit]
        weight = albedo * collision_weight[hit][:, None]
        if explicit_bounces > 0:
            onward = np.zeros(len(points), dtype=np.bool_)
            points_on, views_on, throughput = np.zeros_like(points), np.zeros_like(points), np.zeros_like(points)
            pixels = rows_hit.astype(np.int64) * w + cols_hit  # a pixel's bounces are stratified over its samples
            scatter_onward(values, majorants, rows, points, views, np.tile(medium.phase, (len(points), 1)), pixels,
                           explicit_bounces, seed, s, onward, points_on, views_on, throughput)
            rows_hit, cols_hit = rows_hit[onward], cols_hit[onward]
            points, views, weight = points_on[onward], views_on[onward], weight[onward] * throughput[onward]
        network_samples += len(points)  # the queries: bounces that escaped ask nothing
        scattered, outside = _network_inscattered(scene, model, points, views, chunk, distribution)
        if outside.any():
            index = np.nonzero(outside)[0]
            traced = estimate_inscattered(scene, points[index], views[index],
                                          np.tile(medium.phase, (len(index), 1)), max_bounces, seed=seed,
                                          relative_half_width=None, max_samples=fallback_paths,
                                          first_sample=s * fallback_paths)
            scattered[index] = torch.from_numpy(traced.mean).float()
            fell_back[rows_hit[index], cols_hit[index]] += 1.0
        predicted_sum[rows_hit, cols_hit] += scattered.numpy() * weight
        if progress is not None:
            progress(s + 1, samples)
    seconds = time.perf_counter() - started
    rgba = path_traced / (samples * plan.count)
    rgba[..., :3] += predicted_sum / samples
    return RenderResult(rgba.astype(np.float32), seconds, samples * plan.count * h * w,
                        fallback=(fell_back / samples).astype(np.float32),
                        fallback_fraction=float(fell_back.sum()) / network_samples if network_samples else 0.0)


def _network_inscattered(scene: RenderScene, model: ModelFile, points: np.ndarray, views: np.ndarray, chunk: int,
                         distribution: DescriptorDistribution | None) -> tuple[torch.Tensor, np.ndarray]:
    """The network's L_i (N, 3) at `points` seen along `views`, summed over suns times
    their irradiance, and which points have a descriptor (for any sun) outside
    `distribution` (none without one)."""
    medium = scene.media[0]
    points_t, views_t = torch.from_numpy(points), torch.from_numpy(views)
    scattered = torch.zeros((len(points), 3))
    outside = torch.zeros(len(points), dtype=torch.bool)
    for sun in scene.suns:
        toward = torch.from_numpy(np.ascontiguousarray(sun[None, 0:3])).expand_as(points_t)
        irradiance = torch.from_numpy(sun[3:6].astype(np.float32))
        for start in range(0, len(points), chunk):
            sl = slice(start, start + chunk)
            descriptor = compute_descriptor(medium, points_t[sl], views_t[sl], toward[sl], model.descriptor)
            with torch.no_grad():
                predicted = model.network.predict(descriptor)
                if distribution is not None:
                    outside[sl] |= distribution.outside(descriptor.densities).cpu()
            scattered[sl] += predicted[:, None].cpu() * irradiance
    return scattered, outside.numpy()


FALLBACK_WARNING = 0.05  # fraction of cloud samples path-traced above which the user is told


def fallback_warnings(result: RenderResult) -> list[str]:
    """Warnings about a finished RPNN render: many samples outside the training
    distribution make the image a noisy path-traced one there."""
    fraction = result.fallback_fraction
    if fraction <= FALLBACK_WARNING:
        return []
    return [f"{fraction:.0%} of the samples that hit the cloud were outside the model's training distribution and "
            "were path-traced: expect path-tracing noise there (EXR channel 'fallback' shows where); more samples "
            "reduce it, --method path_trace may be the better choice"]


def load_for_scene(model_path: Path | None, scene_file: SceneFile, scene: RenderScene
                   ) -> tuple[ModelFile, Path, list[str]]:
    """The given model, or the shipped one the scene needs; with the domain warnings."""
    _require_one_volume(scene)
    path = Path(model_path) if model_path is not None else select_model(cloud_size_mfp(scene))
    model = load_model(path, device=scene.media[0].values.device)
    return model, path, check_domain(model, scene_file, scene)
