"""Training data: (descriptor, L_i) pairs on procedural clouds, sharded on disk.

Each shard is one random cloud (a generator of rpnn.volume.generators drawn uniformly
from the split's, with random parameters; the held-out generator in the validation
split only; optical size log-uniform in mean free paths) and `points_per_shard`
samples drawn as in the paper: a random ray from outside the cloud's bounding
sphere, a delta-tracked collision x along it (a free-flight point, so points follow
where light actually interacts), a uniformly random light direction, and
L_i(x, ray direction) for a unit-irradiance delta sun without sky, estimated by the
path tracer's own L_i estimator with a fixed number of paths, or to a relative 95%
confidence target capped at that number.

With `min_albedo` set (conditioned data) every shard draws its own albedo and
Henyey-Greenstein g: the three colour channels carry three albedos through the same
paths, channel 0 exactly 1.0 and channels 1 and 2 with 1 - albedo log-uniform from
0.001 to 1 - min_albedo, and g uniform in `phase_g_range`; the shard keeps L_i per
channel (docs/rpnn.md, "Conditioning").

Shards are safetensors files written atomically; generation is resumable (existing
shards are skipped) and deterministic per (split seed, shard index). Training and
validation use disjoint cloud seeds.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json
import math
import multiprocessing
import signal
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import AbstractContextManager, contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import numpy as np
import torch
from numba import njit
from safetensors import safe_open
from safetensors.torch import load_file, save

from ..atomic import atomic_path
from ..errors import RpnnError
from .descriptor import DescriptorConfig, compute_descriptor
from ..lights import Sun, pack_suns
from ..phase import henyey_greenstein
from ..rng import seed_state
from ..scene.build import RenderScene
from ..tracing.inscatter import estimate_inscattered
from ..tracing.integrator import STREAM_TRAINING_RAYS, sample_collision
from ..volume.grid import Medium
from ..volume.generators import GENERATORS, HELD_OUT, TRAINING_GENERATORS, split_generators

SPLIT_SEEDS = {"train": 0, "validation": 1_000_003}
# The cloud kinds of data whose datagen.json predates the generator settings.
BEFORE_GENERATORS = {"generators": ["cumulus"], "held_out": []}
MAX_CLOUD_DRAWS = 10


@dataclass(frozen=True)
class DatagenConfig:
    points_per_shard: int = 256
    paths_per_point: int = 512  # fixed count (or the cap with relative_ci); shards record the 95% half-width
    relative_ci: float | None = None  # target relative 95% half-width per point (two-stage, unbiased)
    resolution: int = 64
    cloud_size_mfp: tuple[float, float] = (10.0, 200.0)  # cloud extent in mean free paths
    albedo: float = 0.99
    phase_g: float = 0.857
    max_bounces: int = 256
    levels: int = 10
    base_spacing_mfp: float = 0.5
    generators: tuple[str, ...] = TRAINING_GENERATORS  # cloud kinds of both splits (rpnn.volume.generators)
    held_out: tuple[str, ...] = (HELD_OUT,)  # kinds only the validation split adds
    min_albedo: float | None = None  # set: per-shard albedos and g (conditioned data), albedo/phase_g unused
    phase_g_range: tuple[float, float] = (0.0, 0.95)


# The smallest 1 - albedo a conditioned shard's channels 1 and 2 draw: 1000 orders.
MIN_ABSORPTION = 1e-3


def shard_path(folder: Path, index: int) -> Path:
    return Path(folder) / f"shard_{index:05d}.safetensors"


def shard_conditions(config: DatagenConfig, seed: int) -> tuple[np.ndarray, float]:
    """The (3,) channel albedos and the g of a shard, from a random stream of their own
    (the cloud and point draws stay those of unconditioned data)."""
    if config.min_albedo is None:
        return np.full(3, config.albedo), config.phase_g
    rng = np.random.default_rng([seed, 1])
    absorption = np.exp(rng.uniform(math.log(MIN_ABSORPTION), math.log(1.0 - config.min_albedo), size=2))
    return np.concatenate([[1.0], 1.0 - absorption]), float(rng.uniform(*config.phase_g_range))


def _cloud(config: DatagenConfig, rng: np.random.Generator, split: str = "train") -> Medium:
    names = split_generators(config.generators, config.held_out, split)
    # One kind draws nothing: data made before there were generators stays as it was.
    name = names[int(rng.integers(len(names)))] if len(names) > 1 else names[0]
    values = GENERATORS[name].random(rng, config.resolution)
    extent = 2.0  # the grid spans [-1, 1]^3 in world units
    size_mfp = math.exp(rng.uniform(*np.log(config.cloud_size_mfp)))
    h = extent / config.resolution
    index_to_world = np.diag([h, h, h, 1.0])
    index_to_world[:3, 3] = -1.0 + 0.5 * h
    return Medium("training cloud", torch.from_numpy(values), np.zeros(3, dtype=np.int64), index_to_world,
                  size_mfp / extent, np.full(3, config.albedo), henyey_greenstein(config.phase_g))


_RAYS_PER_BATCH = 1024


def _draw_rays(rng: np.random.Generator, n: int, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The random numbers of n rays, drawn ray by ray in a fixed order (the generator's
    state after n rays must not depend on how they are batched): unit directions, radial
    offsets in the entry disc, and (cos, sin) of the offsets' angles."""
    directions = np.empty((n, 3))
    radial = np.empty(n)
    angle = np.empty((n, 2))
    for k in range(n):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        directions[k] = d
        radial[k] = radius * math.sqrt(rng.uniform())
        phi = rng.uniform(0, 2 * math.pi)
        angle[k] = math.cos(phi), math.sin(phi)
    return directions, radial, angle


@njit(cache=True)
def _first_collisions(values, majorants, rows, origins, directions, seed, first_attempt):
    """Distance to each ray's first collision and whether there is one; ray k uses the
    random stream of attempt first_attempt + k."""
    n = origins.shape[0]
    distance = np.empty(n)
    hit = np.empty(n, dtype=np.bool_)
    for k in range(n):
        t, medium, _ = sample_collision(values, majorants, rows, origins[k, 0], origins[k, 1], origins[k, 2],
                                        directions[k, 0], directions[k, 1], directions[k, 2], math.inf,
                                        seed_state(seed, STREAM_TRAINING_RAYS, first_attempt + k))
        distance[k] = t
        hit[k] = medium >= 0
    return distance, hit


def _sample_points(scene: RenderScene, count: int, rng: np.random.Generator, seed: int,
                   first_attempt: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Free-flight points along random rays entering the cloud's bounding sphere, or None
    when fewer than one ray in 200 hits the cloud. Ray k is attempt first_attempt + k
    (its random stream); a cloud that returns None used 200 * count attempts.

    Rays are traced in batches; the generator is left exactly where drawing them one by
    one up to the count-th hit would leave it, so the shards do not depend on the batch."""
    values, majorants, rows, _, _ = scene.kernel_arguments()
    lo, hi = scene.media[0].world_bounds()
    center = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo))
    budget = 200 * count
    points, directions = [], []
    found = 0
    for start in range(0, budget, _RAYS_PER_BATCH):
        n = min(_RAYS_PER_BATCH, budget - start)
        state = rng.bit_generator.state
        d, radial, angle = _draw_rays(rng, n, radius)
        u, v = np.moveaxis(np.linalg.svd(d[:, None, :])[2][:, 1:], 1, 0)  # unit vectors perpendicular to d
        origins = center - 1.01 * radius * d + radial[:, None] * (angle[:, :1] * u + angle[:, 1:] * v)
        distance, hit = _first_collisions(values, majorants, rows, origins, d, seed, first_attempt + start)
        hits = np.flatnonzero(hit)[: count - found]
        points.append(origins[hits] + distance[hits, None] * d[hits])
        directions.append(d[hits])
        found += len(hits)
        if found == count:
            rng.bit_generator.state = state
            _draw_rays(rng, int(hits[-1]) + 1, radius)
            return np.concatenate(points), np.concatenate(directions)
    return None


def _random_directions(rng: np.random.Generator, n: int) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def generate_shard(config: DatagenConfig, split: str, index: int) -> dict[str, torch.Tensor]:
    seed = SPLIT_SEEDS[split] + index
    rng = np.random.default_rng(seed)
    # A random shape can leave the grid nearly empty (its blobs spread out of it; one of the
    # first 2400 training shards): draw another from the same generator, so other shards
    # stay as they were.
    first_attempt = 1
    albedo, g = shard_conditions(config, seed)
    for _ in range(MAX_CLOUD_DRAWS):
        medium = dataclasses.replace(_cloud(config, rng, split), albedo=albedo, phase=henyey_greenstein(g))
        scene = RenderScene([medium], np.zeros((0, 7)), np.zeros(3), camera=None)
        sampled = _sample_points(scene, config.points_per_shard, rng, seed, first_attempt)
        if sampled is not None:
            break
        first_attempt += 200 * config.points_per_shard
    else:
        raise RuntimeError(f"{split} shard {index}: {MAX_CLOUD_DRAWS} random clouds in a row were almost empty")
    points, view = sampled
    toward_light = _random_directions(rng, len(points))
    point_suns = np.stack([pack_suns([Sun(-l, np.ones(3), 0.0)]) for l in toward_light])
    estimate = estimate_inscattered(scene, points, view, np.tile(medium.phase, (len(points), 1)),
                                    config.max_bounces, seed=seed, relative_half_width=config.relative_ci,
                                    max_samples=config.paths_per_point, point_suns=point_suns)
    descriptor = compute_descriptor(medium, torch.from_numpy(points), torch.from_numpy(view),
                                    torch.from_numpy(toward_light),
                                    DescriptorConfig(config.levels, config.base_spacing_mfp))
    shard = {
        "densities": descriptor.densities.to(torch.float16),
        "gamma": descriptor.gamma,
        "cloud_size_mfp": torch.full((len(points),), medium.extinction * 2.0),
    }
    if config.min_albedo is None:
        shard["target"] = torch.from_numpy(estimate.mean.mean(axis=1).astype(np.float32))
        shard["half_width"] = torch.from_numpy(estimate.half_width.mean(axis=1).astype(np.float32))
    else:  # one target per channel and its albedo
        shard["target"] = torch.from_numpy(estimate.mean.astype(np.float32))
        shard["half_width"] = torch.from_numpy(estimate.half_width.astype(np.float32))
        shard["albedo"] = torch.from_numpy(np.tile(albedo, (len(points), 1)).astype(np.float32))
        shard["g"] = torch.full((len(points),), g, dtype=torch.float32)
    return shard


def write_config(folder: Path, config: DatagenConfig) -> None:
    path = Path(folder) / "datagen.json"
    data = asdict(config)
    if path.exists():
        # A setting missing from the file did not exist when the data was made, and new
        # settings default to the old behaviour (relative_ci: None, a fixed path count;
        # BEFORE_GENERATORS: cumulus clouds only; min_albedo: None, one albedo and g).
        existing = {**json.loads(json.dumps(asdict(DatagenConfig()))), **BEFORE_GENERATORS,
                    **json.loads(path.read_text())}
        if existing != json.loads(json.dumps(data)):
            raise ValueError(f"'{folder}' holds data made with other settings ({path}); use a new folder")
        return
    path.write_text(json.dumps(data, indent=2) + "\n")


def generate(folder: Path, split: str, shards: int, config: DatagenConfig,
             progress: Callable[[int, int], None] | None = None, jobs: int = 1) -> int:
    """Make shards 0..shards-1 of `split` in `folder`, skipping those already there;
    returns how many were written. `jobs` > 1: that many worker processes make whole
    shards on one thread each (one process's threads share only a shard's parallel
    loops; docs/rpnn.md, "Thread scaling"); the same files, bit for bit."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_config(folder, config)
    if jobs > 1:
        return write_missing_shards(folder, shards, progress, functools.partial(_worker_processes, config, split, jobs))
    written = 0
    for index in range(shards):
        path = shard_path(folder, index)
        if not path.exists():
            write_shard(path, encode_shard(generate_shard(config, split, index), split))
            written += 1
        if progress is not None:
            progress(index + 1, shards)
    return written


IN_FLIGHT_PER_JOB = 2  # submitted shards per worker: none waits idle, the driver holds few shards' bytes
JOBS_FIX = "rerun with --jobs 1 for the full traceback; rerunning resumes (finished shards are kept)"


@dataclass(frozen=True)
class ShardTasks:
    """Shards made elsewhere (generate's worker processes, a Ray cluster's tasks) as
    write_missing_shards drives them; a task is whatever `submit` returns."""
    window: int  # tasks in flight at once
    submit: Callable[[int], Any]  # a shard index -> the task making that shard
    finished: Callable[[list[Any]], Iterable[Any]]  # waits until some of these tasks end: those
    result: Callable[[Any, int, list[int]], bytes]  # (task, its shard, the shards in flight) -> the file's bytes
    cancel: Callable[[list[Any]], None]  # ends these unfinished tasks at once


def write_missing_shards(folder: Path, shards: int, progress: Callable[[int, int], None] | None,
                         start: Callable[[int], AbstractContextManager[ShardTasks]]) -> int:
    """The driver of generate's worker processes and of Ray's tasks: `window` of the
    shards missing from `folder` in flight, each written atomically as it arrives (in
    shard order where several do) and the next submitted in its place; a cancel or a
    failed shard cancels the rest. `start(missing count)`, entered only when a shard is
    missing, makes the tasks; leaving it ends what ran them. Returns how many were written."""
    todo = missing_shards(folder, shards)
    done = shards - len(todo)
    if progress is not None:
        progress(done, shards)
    if not todo:
        return 0
    with start(len(todo)) as tasks:
        queue = iter(todo)
        pending: dict[Any, int] = {}
        try:
            for index in itertools.islice(queue, tasks.window):
                pending[tasks.submit(index)] = index
            while pending:
                finished = sorted(tasks.finished(list(pending)), key=pending.__getitem__)
                while finished:
                    task = finished.pop(0)
                    index = pending[task]
                    data = tasks.result(task, index, sorted(pending.values()))
                    del pending[task], task  # nothing holds a Ray task now: its bytes leave the object store
                    write_shard(shard_path(folder, index), data)
                    done += 1
                    if progress is not None:
                        progress(done, shards)
                    index = next(queue, None)
                    if index is not None:
                        pending[tasks.submit(index)] = index
        finally:
            if pending:  # a cancel or a failed shard
                tasks.cancel(list(pending))
    return len(todo)


@contextmanager
def _worker_processes(config: DatagenConfig, split: str, jobs: int, missing: int) -> Iterator[ShardTasks]:
    """generate's shards in `jobs` spawned processes running Ray's task body
    (rpnn.cluster.ray_datagen.shard_task, one thread). A cancel or a failed shard ends
    the workers at once."""
    from ..cluster.ray_datagen import shard_task, sources_digest

    digest = sources_digest()
    # spawn, not fork: a forked child inherits numba's and torch's thread pools half set up.
    pool = ProcessPoolExecutor(min(jobs, missing), mp_context=multiprocessing.get_context("spawn"),
                               initializer=_leave_interrupts_to_the_driver)

    def terminate(_unfinished: list[Future]) -> None:  # shutdown alone would wait for the running shards
        for process in list(pool._processes.values()):  # what Python 3.14's terminate_workers() does
            process.terminate()

    try:
        yield ShardTasks(IN_FLIGHT_PER_JOB * jobs,
                         lambda index: _submit_shard(pool, shard_task, config, split, index, digest),
                         lambda futures: wait(futures, return_when=FIRST_COMPLETED)[0],
                         lambda future, index, in_flight: _shard_bytes(future, split, index, in_flight),
                         terminate)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _leave_interrupts_to_the_driver() -> None:
    """A worker ignores Ctrl-C (the terminal sends it to the whole process group): the
    driver ends the workers itself and reports the cancel once."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _submit_shard(pool: ProcessPoolExecutor, shard_task: Callable[..., bytes], config: DatagenConfig,
                  split: str, index: int, digest: str) -> Future:
    """Shard `index` queued on the pool, or the dead-worker RpnnError: a worker killed
    while another shard finished is seen here, when the next shard is submitted."""
    try:
        return pool.submit(shard_task, config, split, index, digest, 1)
    except BrokenProcessPool:
        raise _worker_died(split, [index]) from None


def _shard_bytes(future: Future, split: str, index: int, in_flight: list[int]) -> bytes:
    """A worker's shard, or an RpnnError naming the shard that failed."""
    try:
        return future.result()
    except BrokenProcessPool:
        raise _worker_died(split, in_flight) from None
    except RpnnError:
        raise
    except Exception as exc:
        message = str(exc)
        if not message.startswith(f"{split} shard {index}:"):
            message = f"{split} shard {index}: {type(exc).__name__}: {message}"
        raise RpnnError(message, JOBS_FIX) from exc


def _worker_died(split: str, shards: list[int]) -> RpnnError:
    return RpnnError(f"a datagen worker process died (killed, or out of memory) while {split} shards "
                     f"{', '.join(map(str, shards))} were in flight or being queued",
                     f"check the memory; {JOBS_FIX}")


def encode_shard(tensors: dict[str, torch.Tensor], split: str) -> bytes:
    """A shard's safetensors file as bytes (what a Ray task returns; rpnn.cluster)."""
    return save({k: v.contiguous() for k, v in tensors.items()}, metadata={"split": split})


def write_shard(path: Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def missing_shards(folder: Path, shards: int) -> list[int]:
    """The indices among 0..shards-1 without a shard file in `folder`."""
    return [index for index in range(shards) if not shard_path(folder, index).exists()]


def load_shards(folder: Path, levels: int | None = None) -> dict[str, torch.Tensor]:
    """All shards of a folder concatenated; `levels` keeps the finest levels only.
    Filled shard by shard into tensors of the final size: concatenating whole shards
    held every level twice at its peak (above 16 GB for 14 400 shards)."""
    paths = sorted(Path(folder).glob("shard_*.safetensors"))
    if not paths:
        raise FileNotFoundError(f"no training shards in '{folder}': run `rpnn datagen` first")
    first = load_file(str(paths[0]))
    sizes = []
    for path in paths:
        with safe_open(str(path), framework="pt") as f:
            sizes.append(f.get_slice("densities").get_shape()[0])

    def trimmed(key: str, tensor: torch.Tensor) -> torch.Tensor:
        return tensor[:, :levels] if key == "densities" and levels is not None else tensor

    data = {k: torch.empty((sum(sizes), *trimmed(k, v).shape[1:]), dtype=v.dtype) for k, v in first.items()}
    start = 0
    for path, size in zip(paths, sizes):
        for k, v in load_file(str(path)).items():
            data[k][start:start + size] = trimmed(k, v)
        start += size
    return data
