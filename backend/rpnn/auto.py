"""`--method auto`: per scene, the method that reaches the requested quality fastest.

The request is the noise of the path tracer at the scene's samples per pixel (relMSE,
which falls as 1 / spp for an unbiased estimator and to which a known bias adds). A cheap
pilot counts the work per sample (scatter vertices and shadow-ray tracking steps of the
path tracer's own random walk, the RPNN's network queries) and measures each method's
noise per sample on a small copy of the image; per-unit costs measured on this machine
turn the counts into seconds. The RPNN is a candidate only where its model's domain covers
the scene and its known error is within the request. docs/benchmarks.md, "Auto".
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .compare import RELMSE_EPSILON
from .environment import ENV_LIT
from .errors import RpnnError
from .render import render_path_traced
from .scene.build import RenderScene
from .scene.format import SceneFile

# Seconds per unit of counted work on one thread of the development machine (`python -m
# rpnn.auto calibrate`, docs/benchmarks.md, "Auto"): per camera path, per scatter vertex, per
# shadow-ray tracking step; per network query, per descriptor level and per network weight.
COST_PER_PATH = 3.9e-7
COST_PER_VERTEX = 7.7e-7
COST_PER_STEP = 1.3e-7
COST_PER_LEVEL = 6.6e-6
COST_PER_WEIGHT = 1.0e-10

# A method whose known systematic brightness error exceeds this is never chosen: no speed
# is worth a visibly wrong image (the shipped models' measured bias is 1-2%).
BIAS_TOLERANCE = 0.05
# The shipped models' measured errors on the validation clouds of `rpnn bench rpnn`
# (docs/benchmarks.md, 2026-12-18): relMSE against the noise-free image at 256 spp
# (network bias plus a little noise) with 0 / 1 explicit bounces, over a frame the cloud
# covers half of; their image brightness is within 2%.
MODEL_RELMSE_FLOOR = {
    "rpnn-k5-w64": (0.0011, 0.0007), "rpnn-k6-w64": (0.0007, 0.0004), "rpnn-k7-w32": (0.0010, 0.0007),
    "rpnn-k7-w64": (0.0008, 0.0005), "rpnn-k7-w128": (0.0011, 0.0008)}
FLOOR_COVERAGE = 0.5
MODEL_BRIGHTNESS_BIAS = 0.02
# Models measured on held-out clouds: per lighting, (size in mean free paths, the worst
# |mean ratio - 1| over the measured cases up to that size), the sizes rising. A scene takes
# the first size at or above its own (the error grows with optical depth); beyond the last
# the error is unknown and the model is not used. A scene under a sky takes the worse of
# both tables: its sun is lit as under a black sky. Black sky: the held-out cases of
# `python -m rpnn.bench.generalization` and the model's validation bands (docs/benchmarks.md,
# "Generalization"); a sky: `python -m rpnn.bench.sky_targets` (docs/sky.md, "Targets"). 2026-12-22.
MEASURED_BRIGHTNESS_BIAS = {"rpnn-general-k10-w64": {
    "black sky": ((30.0, 0.016), (300.0, 0.038), (1000.0, 0.11)),
    "sky": ((30.0, 0.029), (300.0, 0.029))}}
# Measured darkening outside the training: 13% (cumulus) to 26% (dense stratus) at albedo
# 1.0 for models trained at 0.99 (taken as linear in the albedo's distance: the worst per
# 0.01); 2% more under a sky, whose multiple scattering the network predicts through its
# sky queries (+1.9% / +2.2% against the path tracer, docs/sky.md).
ALBEDO_BIAS_PER_HUNDREDTH = 0.26
SKY_BIAS = 0.02

PILOT_WIDTH = 24  # the pilot image's longer side in pixels
PILOT_SAMPLES = 8  # one-sample images per method, for the noise per sample
WALK_CAMERA_SAMPLES = 4  # camera samples of the pilot image whose collisions start the walk
WALK_STEPS = 2000  # longest walk counted; longer paths count as this long (a lower bound)
SHADOW_PROBES = 512  # vertices whose shadow rays are counted
PILOT_SEED = 0x5EED_A070


@dataclass
class PathCounts:
    """The path tracer's random walk on the pilot image: per camera ray its scatter
    vertices (0 where it missed), shadow-ray tracking steps per vertex and sun, and per
    vertex toward the sky map (0 without one: a uniform sky is met by escaping rays only)."""
    vertices: np.ndarray
    shadow_steps: float
    suns: int
    truncated: float  # fraction of walks still going at WALK_STEPS
    survive: float = 1.0  # the walk's Russian-roulette probability per scattering
    sky_steps: float = 0.0

    def vertices_up_to(self, limit: int) -> float:
        """Mean vertices per camera path when paths end after `limit` vertices."""
        return float(np.minimum(self.vertices, limit).mean())

    def coverage(self) -> float:
        return float(np.mean(self.vertices > 0))

    def past(self, vertices: int) -> float:
        """Fraction of camera paths with more than `vertices` vertices."""
        return float(np.mean(self.vertices > vertices))

    def reaching(self, bounces: int) -> float:
        """Fraction of camera paths whose first `bounces` scatterings all collide without
        roulette, as the RPNN's explicit bounces (which do not roulette) take them."""
        return self.past(bounces) / self.survive ** bounces

    def explicit_rays(self, bounces: int) -> float:
        """Delta-tracked rays per camera path of `bounces` explicit bounces: one per bounce
        while the earlier ones collided (the first that escapes is the last)."""
        return sum(self.reaching(j) for j in range(bounces))

    def path_seconds(self, limit: int, inside: bool = False) -> float:
        """Predicted seconds of one path-traced camera path shading at most `limit` vertices
        (`inside`: of a path that starts at a collision, as the RPNN's fallback paths do)."""
        v = self.vertices_up_to(limit) / (max(self.coverage(), 1e-9) if inside else 1.0)
        return COST_PER_PATH + COST_PER_VERTEX * v + COST_PER_STEP * v * self.steps_per_vertex()

    def steps_per_vertex(self) -> float:
        """Shadow-ray tracking steps per scatter vertex: toward every sun and the sky map."""
        return self.suns * self.shadow_steps + self.sky_steps


@dataclass
class Candidate:
    method: str
    samples: int = 0
    seconds: float = math.inf  # predicted
    model: Path | None = None
    explicit_bounces: int = 0
    refused: str | None = None  # why it is not a candidate

    def record(self) -> dict:
        if self.refused is not None:
            return {"method": self.method, **({"model": self.model.stem} if self.model else {}),
                    "refused": self.refused}
        return {"method": self.method, "samples": self.samples, "predicted_seconds": round(self.seconds, 3),
                **({"model": self.model.stem, "explicit_bounces": self.explicit_bounces} if self.model else {})}


@dataclass
class AutoChoice:
    chosen: Candidate
    candidates: list[Candidate]
    target_relmse: float
    reason: str
    pilot: dict = field(default_factory=dict)

    def record(self) -> dict:
        """What the EXR attribute `rpnn_auto`, the JSON line and the progress event carry."""
        return {"method": self.chosen.method, "samples": self.chosen.samples, "reason": self.reason,
                "target_relmse": self.target_relmse, "candidates": [c.record() for c in self.candidates],
                "pilot": self.pilot}


def pilot_scene(scene: RenderScene, width: int = PILOT_WIDTH) -> RenderScene:
    """The scene with the same view at `width` pixels on its longer side (no larger)."""
    camera = scene.camera
    scale = min(1.0, width / max(camera.width, camera.height))
    small = dataclasses.replace(camera, width=max(2, round(camera.width * scale)),
                                height=max(2, round(camera.height * scale)))
    pilot = dataclasses.replace(scene, camera=small)
    # replace() drops the cached packed sky: share it, not a second packing (0.5 s and 256 MiB for a 4096 x 2048 map).
    pilot.packed_sky = scene.packed_sky
    return pilot


def noise_per_sample(images: list[np.ndarray]) -> float:
    """relMSE of a one-sample image against the mean (the noise variance of one sample per
    pixel, in relMSE's units), from independent one-sample images. Low for heavy-tailed
    estimators: few images rarely hold their rare bright paths (docs/benchmarks.md, "Auto")."""
    stack = np.stack([np.asarray(i, dtype=np.float64)[..., :3] for i in images])
    mean = stack.mean(axis=0)
    variance = stack.var(axis=0, ddof=1)
    return float(np.mean(variance / (mean * mean + RELMSE_EPSILON)))


def count_paths(scene: RenderScene, max_bounces: int, seed: int = PILOT_SEED) -> PathCounts:
    """Walk the path tracer's paths from the pilot image's camera collisions with the
    shared kernels (delta-tracked collisions, phase sampling, the tracer's Russian roulette
    on the albedo) and count their vertices; count the ratio-tracking steps of the shadow
    rays of SHADOW_PROBES vertices drawn uniformly from all of them, toward every sun and
    toward one direction drawn from the sky map as the tracer's next-event estimate draws it."""
    from .environment import ENV_WIDTH, sample_sky_directions
    from .neural.kernels import camera_collisions, scatter_onward
    from .rng import seed_state
    from .tracing.medium import tracking_steps

    camera = scene.camera
    args = scene.kernel_arguments()
    values, majorants, rows, suns, sky = args
    medium = scene.media[0]
    rng = np.random.default_rng(seed)
    hit = np.zeros((camera.height, camera.width), dtype=np.bool_)
    position = np.zeros((camera.height, camera.width, 3))
    direction = np.zeros_like(position)
    weight = np.zeros(hit.shape)
    starts, views, vertex_counts = [], [], []
    for k in range(WALK_CAMERA_SAMPLES):
        camera_collisions(*args, camera.packed(), seed, k, np.zeros_like(hit), hit, position, direction, weight)
        starts.append(position[hit])
        views.append(direction[hit])
        vertex_counts.append(hit.ravel().astype(np.int64))
    vertices = np.concatenate(vertex_counts)
    points, dirs = np.concatenate(starts), np.concatenate(views)
    walk = np.nonzero(vertices)[0]  # the camera paths that collided, in the order of `points`
    survive = float(np.max(medium.albedo))  # the tracer's roulette keeps a path with its throughput
    probe_keys, probe_points = rng.random(len(points)), points.copy()
    alive = np.arange(len(points))
    steps = min(max_bounces, WALK_STEPS)
    phases = np.tile(medium.phase, (len(points), 1))
    for step in range(steps):
        alive = alive[rng.random(len(alive)) < survive]
        if len(alive) == 0:
            break
        onward = np.zeros(len(alive), dtype=np.bool_)
        new_points, new_dirs, throughput = (np.zeros((len(alive), 3)) for _ in range(3))
        scatter_onward(values, majorants, rows, points[alive], dirs[alive], phases[:len(alive)],
                       alive.astype(np.int64), 1, seed, WALK_CAMERA_SAMPLES + step, onward, new_points, new_dirs,
                       throughput)
        alive = alive[onward]
        points[alive], dirs[alive] = new_points[onward], new_dirs[onward]
        vertices[walk[alive]] += 1
        keys = rng.random(len(alive))
        probe_keys = np.concatenate([probe_keys, keys])
        probe_points = np.concatenate([probe_points, points[alive]])
        if len(probe_keys) > 4 * SHADOW_PROBES:  # keep the smallest keys: a uniform sample of all vertices
            keep = np.argpartition(probe_keys, SHADOW_PROBES)[:SHADOW_PROBES]
            probe_keys, probe_points = probe_keys[keep], probe_points[keep]
    truncated = len(alive) / max(len(walk), 1) if steps == WALK_STEPS else 0.0
    probes = probe_points[np.argsort(probe_keys)[:SHADOW_PROBES]]
    counted, total = 0, 0
    state = seed_state(np.uint64(seed), np.uint64(1), np.uint64(0))
    for x, y, z in probes:
        for sun in suns:
            n, state = tracking_steps(values[0], majorants[0], rows[0], x, y, z, sun[0], sun[1], sun[2], math.inf,
                                      np.uint64(state), True)  # numba hands the state back as a Python int
            total += n
            counted += 1
    sky_steps = 0.0
    if sky[ENV_WIDTH] > 0.0 and sky[ENV_LIT] != 0.0 and len(probes):
        toward, weights = np.zeros((len(probes), 1, 3)), np.zeros((len(probes), 1, 3))
        sample_sky_directions(sky, rng.random((len(probes), 1, 2)), toward, weights)
        for (x, y, z), (dx, dy, dz) in zip(probes, toward[:, 0]):
            n, state = tracking_steps(values[0], majorants[0], rows[0], x, y, z, dx, dy, dz, math.inf,
                                      np.uint64(state), True)
            sky_steps += n / len(probes)
    return PathCounts(vertices, total / max(counted, 1), len(suns), truncated, survive, sky_steps)


def query_seconds(levels: int, weights: int, evaluations: int = 1) -> float:
    """Predicted seconds of one network query: the descriptor's levels and `evaluations`
    forward passes (a conditioned network runs once per distinct channel albedo)."""
    return COST_PER_LEVEL * levels + COST_PER_WEIGHT * weights * evaluations


def rpnn_seconds_per_sample(counts: PathCounts, explicit_bounces: int, traced_paths: int, sky_queries: int,
                            seconds_per_query: float, fallback_fraction: float, fallback_paths: int,
                            fallback_bounces: int) -> float:
    """Predicted seconds of one RPNN pixel sample, as rpnn.neural.renderer.render_rpnn spends them."""
    # Per pixel: traced_paths paths cut after the explicit bounces, one camera ray, the explicit bounces' rays;
    # per query point: a query per sun and sky direction, and (if out of distribution, for any light) the fallback.
    points = counts.reaching(explicit_bounces)
    fallback_path = counts.path_seconds(fallback_bounces, inside=True)
    return (traced_paths * counts.path_seconds(explicit_bounces + 1) + COST_PER_PATH
            + COST_PER_VERTEX * counts.explicit_rays(explicit_bounces)
            + points * ((counts.suns + sky_queries) * seconds_per_query
                        + fallback_fraction * fallback_paths * fallback_path))


def measured_bias(model_name: str, size_mfp: float, sky: bool) -> tuple[float, str] | None:
    """A held-out-measured model's brightness error for a cloud of `size_mfp` under a sky or
    not, and what it rests on (inf beyond the sizes measured); None for the other models."""
    tables = MEASURED_BRIGHTNESS_BIAS.get(model_name)
    if tables is None:
        return None
    worst, basis = 0.0, ""
    for lighting in ("black sky", "sky") if sky else ("black sky",):
        bigger = [(size, bias) for size, bias in tables[lighting] if size_mfp <= size]
        if not bigger:
            largest = tables[lighting][-1][0]
            return math.inf, (f"{model_name} was measured on held-out clouds of up to {largest:g} mfp "
                              f"({lighting}), this one is {size_mfp:.0f}")
        size, bias = bigger[0]
        if bias >= worst:
            worst, basis = bias, f"{model_name}'s measured {bias:.1%} on held-out clouds of up to {size:g} mfp ({lighting})"
    return worst, basis


def known_error(model_path: Path, explicit_bounces: int, scene_file: SceneFile, trained_albedo,
                size_mfp: float) -> tuple[float, float, str]:
    """(relative brightness bias, relMSE floor per unit of cloud coverage, what the bias
    rests on) a model is known to render this scene with: its measured floor, and its
    held-out measurement at the cloud's size (`size_mfp`) or the measured darkening for an
    albedo away from its training albedo or a sky (unknown models: the worst shipped floor)."""
    floors = MODEL_RELMSE_FLOOR.get(model_path.stem)
    floor = (max(f[min(explicit_bounces, 1)] for f in MODEL_RELMSE_FLOOR.values()) if floors is None
             else floors[min(explicit_bounces, 1)]) / FLOOR_COVERAGE
    trained = np.atleast_1d(np.asarray(trained_albedo, dtype=np.float64))
    albedo = np.asarray(scene_file.volumes[0].albedo, dtype=np.float64)
    lo, hi = float(trained.min()), float(trained.max())
    distance = float(np.max(np.maximum(lo - albedo, 0.0) + np.maximum(albedo - hi, 0.0)))
    sky = _has_sky(scene_file)
    measured = measured_bias(model_path.stem, size_mfp, sky)
    if measured is None:
        bias = MODEL_BRIGHTNESS_BIAS + (SKY_BIAS if sky else 0.0)
        basis = f"{'a sky' if sky else 'no sky'}"
    else:
        bias, basis = measured
    bias += ALBEDO_BIAS_PER_HUNDREDTH * distance / 0.01
    basis += f", albedo {max(scene_file.volumes[0].albedo):g} against the training albedo {trained_albedo}"
    return bias, floor + bias * bias, basis


def _has_sky(scene_file: SceneFile) -> bool:
    return scene_file.sky_map is not None or float(np.max(scene_file.sky_radiance)) > 0.0


def choose(scene_file: SceneFile, scene: RenderScene, samples: int, max_bounces: int, model_path: Path | None = None,
           explicit_bounces: int | str = "auto", direct_samples: int = 8, fallback_paths: int = 4) -> AutoChoice:
    """The method (path tracing, or the RPNN with the scene's model) predicted to reach the
    path tracer's noise at `samples` spp fastest, with every candidate and the reason."""
    pixels = scene.camera.width * scene.camera.height
    pilot = pilot_scene(scene)
    traced = [render_path_traced(pilot, 1, PILOT_SEED + k, max_bounces).rgba for k in range(PILOT_SAMPLES)]
    pt_noise = noise_per_sample(traced)
    target = pt_noise / samples
    if len(scene.media) != 1:
        pt = Candidate("path_trace", samples)
        rpnn = Candidate("rpnn", refused=f"the scene has {len(scene.media)} volumes; the RPNN renders one")
        return AutoChoice(pt, [pt, rpnn], target, f"path tracing: {rpnn.refused}",
                          {"path_trace_noise_per_sample": pt_noise})
    counts = count_paths(pilot, max_bounces)
    pt = Candidate("path_trace", samples, samples * pixels * counts.path_seconds(max_bounces + 1))
    rpnn, rpnn_facts = _rpnn_candidate(scene_file, scene, pilot, counts, target, model_path, explicit_bounces,
                                       direct_samples, fallback_paths)
    facts = {"path_trace_noise_per_sample": round(pt_noise, 6), "coverage": round(counts.coverage(), 4),
             "path_trace_vertices_per_path": round(counts.vertices_up_to(max_bounces + 1), 3),
             "shadow_steps_per_ray": round(counts.shadow_steps, 3),
             "sky_map_shadow_steps_per_vertex": round(counts.sky_steps, 3),
             "walks_truncated": round(counts.truncated, 4),
             **rpnn_facts}
    if rpnn.refused is not None:
        return AutoChoice(pt, [pt, rpnn], target, f"path tracing: the RPNN is not a candidate: {rpnn.refused}",
                          facts)
    best, other = (rpnn, pt) if rpnn.seconds < pt.seconds else (pt, rpnn)
    names = {"path_trace": "path tracing", "rpnn": "the RPNN"}
    reason = (f"{names[best.method]}: predicted {best.seconds:.3g} s at {best.samples} spp against "
              f"{names[other.method]}'s {other.seconds:.3g} s at {other.samples} spp for the path tracer's noise at "
              f"{samples} spp (relMSE {target:.3g})")
    return AutoChoice(best, [pt, rpnn], target, reason, facts)


def _rpnn_candidate(scene_file: SceneFile, scene: RenderScene, pilot: RenderScene, counts: PathCounts, target: float,
                    model_path: Path | None, explicit_bounces: int | str, direct_samples: int,
                    fallback_paths: int) -> tuple[Candidate, dict]:
    """The RPNN with the scene's model: refused, or its samples for `target` and predicted seconds."""
    from .neural.catalogue import model_for_scene
    from .neural.domain import check_domain, cloud_size_mfp
    from .neural.model_io import load_model
    from .neural.plan import explicit_bounces_for, plan_direct_samples
    from .neural.renderer import SKY_DIRECTIONS, render_rpnn

    path = model_for_scene(model_path, scene_file, scene)  # the model the render will load
    model = load_model(path, device=scene.media[0].values.device)  # a broken model file is an error, not a refusal
    try:
        check_domain(model, scene_file, scene)
    except RpnnError as exc:
        return Candidate("rpnn", model=path, refused=exc.problem), {}
    # The trained albedo range (a conditioned model's data spans one; datagen's `albedo` is then unused).
    trained_albedo = model.domain.get("albedo", [0.0, 1.0])
    size_mfp = cloud_size_mfp(scene)
    coverage = counts.coverage()
    conditioned = model.network.config.conditioned
    bounces = explicit_bounces_for(1, conditioned) if explicit_bounces == "auto" else int(explicit_bounces)
    facts: dict = {}
    for attempt in range(2):  # `auto` explicit bounces depend on the samples, which depend on the estimator's noise
        bias, floor, basis = known_error(path, bounces, scene_file, trained_albedo, size_mfp)
        if bias > BIAS_TOLERANCE:
            return Candidate("rpnn", model=path, refused=(
                f"its known brightness error on this scene is {'unmeasured' if math.isinf(bias) else f'{bias:.0%}'} "
                f"({basis}), more than the {BIAS_TOLERANCE:.0%} Auto accepts")), facts
        floor *= coverage
        if floor >= target:
            return Candidate("rpnn", model=path, refused=(
                f"its known error (relMSE {floor:.2g}) is above the path tracer's noise at the requested samples "
                f"({target:.2g})")), facts
        images, fallback = [], 0.0
        for k in range(PILOT_SAMPLES):
            result = render_rpnn(pilot, model, 1, PILOT_SEED + k, fallback_paths=fallback_paths,
                                 direct_samples=direct_samples, explicit_bounces=bounces)
            images.append(result.rgba)
            fallback += result.fallback_fraction / PILOT_SAMPLES
        noise = noise_per_sample(images)
        samples = max(1, math.ceil(noise / (target - floor)))
        # The second pass keeps its bounces: noise, floor and samples were measured with them.
        if explicit_bounces != "auto" or attempt == 1 or explicit_bounces_for(samples, conditioned) == bounces:
            break
        bounces = explicit_bounces_for(samples, conditioned)
    plan = plan_direct_samples(pilot, PILOT_SEED, direct_samples, bounces > 0)
    weights = sum(p.numel() for p in model.network.parameters())
    evaluations = len(set(float(a) for a in scene.media[0].albedo)) if model.network.config.conditioned else 1
    sky_queries = 0 if scene.packed_sky[ENV_LIT] == 0.0 else SKY_DIRECTIONS
    queries = counts.reaching(bounces) * (counts.suns + sky_queries)
    per_sample = rpnn_seconds_per_sample(counts, bounces, plan.count, sky_queries,
                                         query_seconds(model.descriptor.levels, weights, evaluations), fallback,
                                         fallback_paths, int(model.domain.get("max_bounces", 256)))
    pixels = scene.camera.width * scene.camera.height
    facts.update(rpnn_noise_per_sample=round(noise, 6), rpnn_known_relmse=round(floor, 6),
                 rpnn_known_brightness_bias=bias, rpnn_queries_per_sample=round(queries, 4),
                 rpnn_fallback_fraction=round(fallback, 4))
    return Candidate("rpnn", samples, samples * pixels * per_sample, path, bounces), facts


def calibrate(widths: tuple[int, ...] = (32, 64), samples: int = 8) -> dict:
    """Fit the per-unit costs on this machine: the path tracer's seconds against its counted
    camera paths, vertices and shadow steps on the bundled benchmark scenes (with bounce
    limits 0 and 2 besides their own, which separate the per-path from the per-vertex cost),
    and each shipped model's seconds per query against its levels and weights. Timings are
    the fastest of three. Run on one thread."""
    import json
    import tempfile

    import torch

    from .bench.common import scene_copy
    from .neural.catalogue import shipped_models
    from .scene.build import build_render_scene
    from .scene.format import load_scene_file

    bench = Path(__file__).resolve().parents[2] / "samples" / "bench"
    rows, targets = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("thin", "medium", "dense", "box"):
            for width in widths:
                scene_file = load_scene_file(scene_copy(bench / f"{name}.json", width, Path(tmp), f"{name}.json"))
                scene = build_render_scene(scene_file)
                pixels = scene.camera.width * scene.camera.height
                for limit in (0, 2, scene_file.render.max_bounces):
                    render_path_traced(scene, 1, 0, limit)  # compiled and warm
                    counts = count_paths(scene, limit)
                    seconds = min(render_path_traced(scene, samples, 1, limit).seconds for _ in range(3))
                    v = counts.vertices_up_to(limit + 1)
                    paths = samples * pixels
                    rows.append([paths, paths * v, paths * v * counts.steps_per_vertex()])
                    targets.append(seconds)
        medium = build_render_scene(load_scene_file(scene_copy(bench / "medium.json", 32, Path(tmp))))
    costs = _non_negative_fit(np.array(rows), np.array(targets))
    fit = np.array(rows) @ costs
    queries = [_query_timing(medium, levels, path) for levels, _, path in shipped_models()]
    design = np.array([[q["levels"], q["weights"]] for q in queries])
    measured = np.array([q["descriptor_seconds"] + q["network_seconds"] for q in queries])
    query_costs = _non_negative_fit(design, measured)
    result = {"threads": torch.get_num_threads(), "cost_per_path": costs[0], "cost_per_vertex": costs[1],
              "cost_per_step": costs[2],
              "path_fit_relative_errors": (fit / np.array(targets) - 1).round(3).tolist(),
              "cost_per_level": query_costs[0], "cost_per_weight": query_costs[1],
              "query_fit_relative_errors": (design @ query_costs / measured - 1).round(3).tolist(),
              "queries": queries}
    print(json.dumps(result, indent=2, default=float))
    return result


def _non_negative_fit(design: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """Least squares of the relative errors with every cost >= 0: a cost the fit makes
    negative (timing noise on a shared machine) is set to 0 and the rest refitted."""
    active = np.ones(design.shape[1], dtype=bool)
    relative = design / measured[:, None]
    while True:
        costs = np.zeros(design.shape[1])
        costs[active], *_ = np.linalg.lstsq(relative[:, active], np.ones(len(measured)), rcond=None)
        if (costs >= 0).all():
            return costs
        active &= costs > 0


def _query_timing(scene: RenderScene, levels: int, path: Path, n: int = 8192) -> dict:
    """Seconds per query of a shipped model on `n` camera-ray collisions of `scene`: its
    descriptor gather and its forward pass, each the fastest of three."""
    import time

    import torch

    from .neural.descriptor import compute_descriptor
    from .neural.model_io import load_model

    model = load_model(path)
    points = count_points_inside(scene, n)
    views = torch.nn.functional.normalize(torch.randn(n, 3, dtype=torch.float64), dim=1)
    toward = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64).expand_as(views)
    gather, forward = math.inf, math.inf
    for _ in range(4):  # the first builds the mip levels
        started = time.perf_counter()
        descriptor = compute_descriptor(scene.media[0], points, views, toward, model.descriptor)
        gathered = time.perf_counter()
        # A conditioned network costs the same at any albedo and g: time it at the legacy models' ones.
        conditions = (torch.tensor(0.99), torch.tensor(0.857)) if model.network.config.conditioned else ()
        with torch.no_grad():
            model.network.predict(descriptor, *conditions)
        gather, forward = min(gather, gathered - started), min(forward, time.perf_counter() - gathered)
    return {"model": path.stem, "levels": levels, "weights": sum(p.numel() for p in model.network.parameters()),
            "descriptor_seconds": gather / n, "network_seconds": forward / n}


def count_points_inside(scene: RenderScene, n: int):
    """`n` camera-ray collision points of the scene (where the RPNN queries), as a float64 tensor."""
    import torch

    from .neural.kernels import camera_collisions

    camera = scene.camera
    args = scene.kernel_arguments()
    hit = np.zeros((camera.height, camera.width), dtype=np.bool_)
    position = np.zeros((camera.height, camera.width, 3))
    direction, weight = np.zeros_like(position), np.zeros(hit.shape)
    points, k = [], 0
    while sum(len(p) for p in points) < n:
        camera_collisions(*args, camera.packed(), PILOT_SEED, k, np.zeros_like(hit), hit, position, direction, weight)
        points.append(position[hit])
        k += 1
    return torch.from_numpy(np.concatenate(points)[:n])


def profile_rpnn(scene_path: Path, samples: int = 16, explicit_bounces: int = 1) -> dict:
    """Where one RPNN render's time goes: wall time inside the renderer's parts (the
    path-traced orders, the camera collisions, the explicit bounces, the descriptor gather,
    the network's forward pass, the out-of-distribution test, the fallback paths), timed by
    wrapping them, and the rest (numpy bookkeeping)."""
    import json
    import time

    from .neural import renderer
    from .neural.catalogue import load_for_scene
    from .neural.ood import DescriptorDistribution
    from .scene.build import build_render_scene
    from .scene.format import load_scene_file

    scene_file = load_scene_file(scene_path)
    scene = build_render_scene(scene_file)
    model, model_path, _ = load_for_scene(None, scene_file, scene)
    renderer.render_rpnn(scene, model, 1, 0, explicit_bounces=explicit_bounces)  # compiled and warm
    point = count_points_inside(scene, 1).numpy()
    renderer.estimate_inscattered(scene, point, point * 0 + [0.0, 0.0, 1.0], scene.media[0].phase[None], 1, seed=0,
                                  relative_half_width=None, max_samples=1)  # the fallback's kernels too
    spent: dict[str, float] = {}
    calls: dict[str, int] = {}

    def timed(name, function):
        def wrapper(*args, **kwargs):
            started = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                spent[name] = spent.get(name, 0.0) + time.perf_counter() - started
                calls[name] = calls.get(name, 0) + (len(args[1]) if name == "descriptor gather" else 1)
        return wrapper

    parts = {"path-traced orders": (renderer, "render_samples"), "camera collisions": (renderer, "camera_collisions"),
             "explicit bounces": (renderer, "scatter_onward"), "descriptor gather": (renderer, "compute_descriptor"),
             "fallback paths": (renderer, "estimate_inscattered"),
             "out-of-distribution test": (DescriptorDistribution, "outside")}
    network = model.network
    originals = {name: getattr(owner, attribute) for name, (owner, attribute) in parts.items()}
    original_predict = network.predict
    try:
        for name, (owner, attribute) in parts.items():
            setattr(owner, attribute, timed(name, originals[name]))
        network.predict = timed("network forward pass", original_predict)
        result = renderer.render_rpnn(scene, model, samples, 1, explicit_bounces=explicit_bounces)
    finally:
        for name, (owner, attribute) in parts.items():
            setattr(owner, attribute, originals[name])
        del network.predict
    queries = calls.get("descriptor gather", 0)
    split = {name: {"seconds": round(seconds, 3), "share": round(seconds / result.seconds, 3)}
             for name, seconds in spent.items()}
    split["rest"] = {"seconds": round(result.seconds - sum(spent.values()), 3),
                     "share": round(1 - sum(spent.values()) / result.seconds, 3)}
    report = {"scene": str(scene_path), "model": model_path.stem, "samples": samples,
              "explicit_bounces": explicit_bounces, "pixels": scene.camera.width * scene.camera.height,
              "seconds": round(result.seconds, 3), "queries": queries,
              "microseconds_per_query": {name: round(1e6 * spent[name] / max(queries, 1), 2)
                                         for name in ("descriptor gather", "network forward pass") if name in spent},
              "split": split}
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    import argparse

    from .process import set_threads, tune_for_rendering, use_kernel_cache_of_these_sources

    parser = argparse.ArgumentParser(prog="python -m rpnn.auto", description="Auto's per-unit costs and the RPNN's "
                                     "time per part, measured on this machine (one thread by default).")
    parser.add_argument("what", choices=("calibrate", "profile"))
    parser.add_argument("--scene", type=Path, help="profile: the scene file")
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--explicit-bounces", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1)
    options = parser.parse_args()
    use_kernel_cache_of_these_sources()
    tune_for_rendering()
    set_threads(options.threads)
    if options.what == "calibrate":
        calibrate()
    else:
        profile_rpnn(options.scene, options.samples, options.explicit_bounces)
