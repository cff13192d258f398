"""The RPNN renderer (Kallweit et al. 2017, sec. 6): albedo x (direct sun + the
network's L_i per sun x its irradiance + the sky's, `sky_directions` network queries
toward sampled sky directions x radiance / pdf) at collisions along camera rays.

The direct sun and sky are the path tracer's estimator cut after the first scattering
(`direct_samples` per network sample, as the sample plan decides); the network is
queried at the camera ray's collision, or `explicit_bounces` phase-sampled scatterings
later (the path-traced term then covers orders 1..n+1), and in forced pixels at the
forced scattering weighted by its collision estimate. Samples whose descriptor lies
outside the model's training distribution get L_i from `fallback_paths` path-traced
paths instead. The estimator, its parts and their measurements: docs/rpnn.md,
"Renderer" and "Out-of-distribution fallback".
"""

from __future__ import annotations

import time

import numpy as np
import torch

from ..errors import RpnnError
from ..render import Progress, RenderResult
from ..scene.build import RenderScene
from ..tracing.image import render_samples
from ..environment import ENV_LIT, sample_sky_directions
from ..phase import mean_cosine
from ..tracing.inscatter import estimate_inscattered
from ..tracing.integrator import R2_ALPHA_1, R2_ALPHA_2, STREAM_SKY_QUERIES
from ..tracing.pacing import Pacer
from .descriptor import compute_descriptor
from .domain import require_one_material
from .kernels import camera_collisions, scatter_onward
from .model_io import ModelFile
from .ood import DescriptorDistribution
from .plan import DIRECT_SAMPLES, plan_direct_samples

# Network queries toward the sky per network sample (docs/sky.md, "Directions per sample").
SKY_DIRECTIONS = 4


def render_rpnn(scene: RenderScene, model: ModelFile, samples: int, seed: int, progress: Progress | None = None,
                chunk: int = 8192, fallback_paths: int = 4, direct_samples: int = DIRECT_SAMPLES,
                explicit_bounces: int = 0, adaptive_direct: bool = True,
                sky_directions: int = SKY_DIRECTIONS) -> RenderResult:
    """RPNN render with `samples` network samples per pixel and `direct_samples` times
    as many path-traced samples of the first `explicit_bounces` + 1 scattering orders
    (see the module docstring; with explicit bounces half as many, some forced, as
    `plan_direct_samples` decides, unless `adaptive_direct` is False); the network
    predicts the rest, queried `explicit_bounces` phase-sampled scatterings after the
    camera ray's collision (0: at the collision, the paper's estimator). `fallback_paths` = 0 turns the out-of-distribution
    fallback off (it is off anyway for a model without a descriptor distribution). A sky
    adds `sky_directions` queries per network sample (its light is linear: an integral
    over directional lights), each toward a sampled sky direction weighted radiance / pdf."""
    if explicit_bounces < 0:
        raise RpnnError(f"explicit_bounces is {explicit_bounces}", "use 0 (the paper's estimator) or more")
    if sky_directions < 1:
        raise RpnnError(f"sky_directions is {sky_directions}", "use 1 or more")
    require_one_material(scene)  # the network and the fallback see one material
    camera = scene.camera
    h, w = camera.height, camera.width
    medium = scene.media[0]  # every volume's material
    args = scene.kernel_arguments()
    values, majorants, rows, _, sky = args
    sky_queries = 0 if sky[ENV_LIT] == 0.0 else sky_directions
    # A pixel's sky directions over all its samples: R2 lattice points j = s K + k with a
    # random shift per pixel (as the explicit bounces), each still following the sky's pdf.
    sky_shift = np.random.default_rng([seed, STREAM_SKY_QUERIES]).random((h * w, 2))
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
    # The forced first scattering traces one volume: several are delta tracked throughout.
    adaptive = adaptive_direct and explicit_bounces > 0 and len(scene.media) == 1
    plan = plan_direct_samples(scene, seed, direct_samples, adaptive)
    distribution = model.distribution if fallback_paths > 0 else None
    max_bounces = int(model.domain.get("max_bounces", 256))
    estimators = plan.estimators
    # Progress within a sample pass follows the path-traced pixels, which take this share
    # of a pass (measured on the last pass; the network's part is reported when it ends).
    traced_share = 0.5
    traced_work = 0.0

    def chunk_done(work: float) -> None:
        nonlocal traced_work
        traced_work += work
        if progress is not None:
            progress(s + traced_share * traced_work / pass_work, samples)

    pacer = Pacer(chunk_done)
    quiet = Pacer()
    pass_work = float(plan.count * h * w)
    for s in range(samples):
        pass_started = time.perf_counter()
        traced_work = 0.0
        # Scattering orders 1..explicit_bounces + 1 and the sky: the path tracer cut there.
        render_samples(*args, cam, seed, s, s + 1, plan.count, estimators, explicit_bounces, path_traced, pacer)
        traced_seconds = time.perf_counter() - pass_started
        camera_collisions(*args, cam, seed, s, plan.forced, hit, position, direction, collision_weight, quiet)
        rows_hit, cols_hit = np.nonzero(hit)  # the same row-major order as position[hit]
        points, views = position[hit], direction[hit]
        weight = albedo * collision_weight[hit][:, None]
        if explicit_bounces > 0:
            onward = np.zeros(len(points), dtype=np.bool_)
            points_on, views_on, throughput = np.zeros_like(points), np.zeros_like(points), np.zeros_like(points)
            pixels = rows_hit.astype(np.int64) * w + cols_hit  # a pixel's bounces are stratified over its samples
            scatter_onward(values, majorants, rows, points, views, np.tile(medium.phase, (len(points), 1)), pixels,
                           explicit_bounces, seed, s, onward, points_on, views_on, throughput, quiet)
            rows_hit, cols_hit = rows_hit[onward], cols_hit[onward]
            points, views, weight = points_on[onward], views_on[onward], weight[onward] * throughput[onward]
        network_samples += len(points)  # the queries: bounces that escaped ask nothing
        toward_sky = np.zeros((len(points), sky_queries, 3))
        sky_weights = np.zeros((len(points), sky_queries, 3))
        if sky_queries:
            lattice = s * sky_queries + np.arange(sky_queries)[None, :, None]
            uniforms = (lattice * np.array([R2_ALPHA_1, R2_ALPHA_2])
                        + sky_shift[rows_hit * w + cols_hit][:, None, :]) % 1.0
            sample_sky_directions(sky, np.ascontiguousarray(uniforms), toward_sky, sky_weights)
        scattered, outside = _network_inscattered(scene, model, points, views, chunk, distribution, toward_sky,
                                                  sky_weights)
        if outside.any():
            index = np.nonzero(outside)[0]
            traced = estimate_inscattered(scene, points[index], views[index],
                                          np.tile(medium.phase, (len(index), 1)), max_bounces, seed=seed,
                                          relative_half_width=None, max_samples=fallback_paths,
                                          first_sample=s * fallback_paths, direct_sky=False)
            scattered[index] = torch.from_numpy(traced.mean).float()
            fell_back[rows_hit[index], cols_hit[index]] += 1.0
        predicted_sum[rows_hit, cols_hit] += scattered.numpy() * weight
        traced_share = traced_seconds / max(time.perf_counter() - pass_started, 1e-9)
        if progress is not None:
            progress(s + 1, samples)
    seconds = time.perf_counter() - started
    rgba = path_traced / (samples * plan.count)
    # direct: the path-traced orders 1..explicit_bounces + 1 and the sky; multiple: the network's L_i (or its fallback)
    parts = {"direct": rgba[..., :3].astype(np.float32), "multiple": (predicted_sum / samples).astype(np.float32)}
    rgba[..., :3] += predicted_sum / samples
    return RenderResult(rgba.astype(np.float32), seconds, samples * plan.count * h * w,
                        fallback=(fell_back / samples).astype(np.float32), parts=parts,
                        fallback_fraction=float(fell_back.sum()) / network_samples if network_samples else 0.0)


def _network_inscattered(scene: RenderScene, model: ModelFile, points: np.ndarray, views: np.ndarray, chunk: int,
                         distribution: DescriptorDistribution | None, toward_sky: np.ndarray,
                         sky_weights: np.ndarray) -> tuple[torch.Tensor, np.ndarray]:
    """The network's L_i (N, 3) at `points` seen along `views`, summed over suns times
    their irradiance and over the sky directions `toward_sky` (N, K, 3) times their
    `sky_weights` (N, K, 3) / K, and which points have a descriptor (for any light)
    outside `distribution` (none without one)."""
    medium = scene.media[0]  # every volume's material
    points_t, views_t = torch.from_numpy(points), torch.from_numpy(views)
    scattered = torch.zeros((len(points), 3))
    outside = torch.zeros(len(points), dtype=torch.bool)
    lights = [(torch.from_numpy(np.ascontiguousarray(sun[None, 0:3])).expand_as(points_t),
               torch.from_numpy(sun[3:6].astype(np.float32)).expand(len(points), 3)) for sun in scene.suns]
    count = toward_sky.shape[1]
    lights += [(torch.from_numpy(np.ascontiguousarray(toward_sky[:, k])),
                torch.from_numpy((sky_weights[:, k] / count).astype(np.float32))) for k in range(count)]
    for toward, weight in lights:
        for start in range(0, len(points), chunk):
            sl = slice(start, start + chunk)
            descriptor = compute_descriptor(scene.media, points_t[sl], views_t[sl], toward[sl], model.descriptor)
            with torch.no_grad():
                predicted = _predict_channels(model, descriptor, medium)
                if distribution is not None:
                    outside[sl] |= distribution.outside(descriptor.densities).cpu()
            scattered[sl] += predicted.cpu() * weight[sl]
    return scattered, outside.numpy()


def _predict_channels(model: ModelFile, descriptor, medium) -> torch.Tensor:
    """(N, 3) L_i per colour channel. A conditioned network is asked once per distinct
    channel albedo (light transport separates by channel when only the albedo is
    coloured), with the medium's mean cosine as g (a Mie fit's too: the orders the
    network predicts follow the mean cosine, docs/rpnn.md); an older one once for all."""
    network = model.network
    if not network.config.conditioned:
        return network.predict(descriptor)[:, None].expand(-1, 3)
    device = descriptor.densities.device
    g = torch.tensor(mean_cosine(medium.phase), device=device)
    channels = [float(a) for a in medium.albedo]
    per_albedo = {a: network.predict(descriptor, torch.tensor(a, device=device), g) for a in set(channels)}
    return torch.stack([per_albedo[a] for a in channels], dim=-1)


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
