"""Ray's overhead on datagen: `python -m rpnn.cluster.bench` times the same shards made
by `rpnn datagen` locally (one process, numba's threads over each shard's points), by
a pool of one-thread local processes (one per CPU: Ray's work without Ray), and on a
local Ray cluster of as many one-CPU workers (the driver writing what the tasks return,
as `--ray` does, and the workers writing their shards themselves), interleaved round by
round so the machine's other load falls on all alike; prints shards per second and the
times relative to the local run."""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import multiprocessing
import os
import statistics
import tempfile
import time
from pathlib import Path

from ..process import set_threads, use_kernel_cache_of_these_sources
from .ray_datagen import generate_on_ray, import_ray, shard_task, sources_digest

LOOPBACK_ONLY = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}


def _one_thread_shard(config, split: str, index: int, folder: str, digest: str) -> None:
    """One shard on one thread, made by Ray's task body and written by the process that
    made it: the task of the local process pool, and of the Ray design where workers
    write to shared storage."""
    from ..neural.datagen import shard_path, write_shard

    write_shard(shard_path(Path(folder), index), shard_task(config, split, index, digest, 1))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--shards", type=int, default=16, help="shards per run")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--cpus", type=int, default=os.cpu_count() or 1, help="threads, and Ray workers")
    parser.add_argument("--points-per-shard", type=int, default=128)  # the shipped data's shards
    parser.add_argument("--paths-per-point", type=int, default=512)
    parser.add_argument("--resolution", type=int, default=64)
    args = parser.parse_args(argv)
    os.environ.update(LOOPBACK_ONLY)
    use_kernel_cache_of_these_sources()
    set_threads(args.cpus)
    from ..neural.datagen import DatagenConfig, generate, missing_shards, shard_path, write_shard

    config = DatagenConfig(points_per_shard=args.points_per_shard, paths_per_point=args.paths_per_point,
                           resolution=args.resolution)
    ray = import_ray()
    ray.init(num_cpus=args.cpus, include_dashboard=False, object_store_memory=100 << 20,
             _node_ip_address="127.0.0.1", logging_level="WARNING")
    writing = ray.remote(num_cpus=1, max_retries=3)(_one_thread_shard)
    digest = sources_digest()
    pool = concurrent.futures.ProcessPoolExecutor(args.cpus, mp_context=multiprocessing.get_context("spawn"))
    seconds: dict[str, list[float]] = {"local": [], "local processes": [], "ray, driver writes": [],
                                       "ray, workers write": []}

    def run(name: str, folder: Path, first: int) -> None:
        started = time.perf_counter()
        if name == "local":
            generate(folder, "train", first + args.shards, config)  # the warm-up's shards are there
        elif name == "local processes":
            list(pool.map(_one_thread_shard, *zip(*[(config, "train", i, str(folder), digest)
                                                    for i in missing_shards(folder, first + args.shards)])))
        elif name == "ray, driver writes":
            generate_on_ray(folder, "train", first + args.shards, config, "auto")
        else:
            ray.get([writing.remote(config, "train", i, str(folder), digest)
                     for i in missing_shards(folder, first + args.shards)])
        seconds[name].append(time.perf_counter() - started)
        assert not missing_shards(folder, first + args.shards)

    with tempfile.TemporaryDirectory(prefix="rpnn-cluster-bench-") as scratch:
        # Warm-up: every process loads the kernels; shards 0..cpus-1 are then kept.
        warm = Path(scratch) / "warm"
        generate(warm, "train", args.cpus, config)
        generate_on_ray(Path(scratch) / "warm-ray", "train", 2 * args.cpus, config, "auto")
        (Path(scratch) / "warm-pool").mkdir()
        list(pool.map(_one_thread_shard, *zip(*[(config, "train", i, str(Path(scratch) / "warm-pool"), digest)
                                                for i in range(2 * args.cpus)])))
        names = list(seconds)
        for r in range(args.rounds):
            for name in names[r % len(names):] + names[:r % len(names)]:  # rotate who goes first
                folder = Path(scratch) / f"{r}-{name.replace(' ', '').replace(',', '-')}"
                folder.mkdir()
                for path in warm.iterdir():  # the same shards to make in each run: cpus..cpus+shards-1
                    os.link(path, folder / path.name)
                run(name, folder, args.cpus)
        # The driver's own work per shard, the bound on its shards per second: fetch one from
        # the object store and write it (here shared memory and a local disk).
        shard = shard_path(warm, 0).read_bytes()
        started = time.perf_counter()
        for _ in range(20):
            write_shard(Path(scratch) / "driver.safetensors", ray.get(ray.put(shard)))
        driver_seconds = (time.perf_counter() - started) / 20
    ray.shutdown()
    pool.shutdown()
    rates = {name: args.shards / statistics.median(values) for name, values in seconds.items()}
    print(json.dumps({"shards": args.shards, "rounds": args.rounds, "cpus": args.cpus, "config": vars(args),
                      "seconds": seconds, "shards_per_second": rates, "shard_bytes": len(shard),
                      "driver_seconds_per_shard": driver_seconds,
                      "time_relative_to_local": {name: rates["local"] / rate for name, rate in rates.items()},
                      "ray_time_relative_to_local_processes": rates["local processes"] / rates["ray, driver writes"]},
                     indent=1))


if __name__ == "__main__":
    main()
