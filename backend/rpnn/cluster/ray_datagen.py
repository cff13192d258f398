"""`rpnn datagen --ray`: each missing shard is one Ray task running the local
generator (rpnn.neural.datagen.generate_shard) and returning the shard file's bytes;
the driver writes each atomically as it arrives, so workers need no shared storage and
a worker that dies mid-shard leaves nothing behind (Ray retries its task)."""

from __future__ import annotations

import functools
import signal
import socket
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterator

from ..errors import RpnnError
from ..process import PACKAGE, kernel_cache_dir, set_threads, use_kernel_cache_of_these_sources

if TYPE_CHECKING:  # imported where used: a worker must set its kernel cache before the kernels load
    from ..neural.datagen import ShardTasks

RAY_FIX = "install the cluster extra (pip install './backend[cluster]', which brings ray 2.60), or drop --ray"
RETRIES = 3  # re-runs of a shard whose worker or node died
CONNECT_SECONDS = 10
IN_FLIGHT_PER_CPU = 2  # submitted tasks per cluster CPU: keeps every CPU busy, bounds the driver's queue


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise RpnnError("--ray needs Ray, which is not installed", RAY_FIX) from None
    return ray


@functools.cache
def sources_digest() -> str:
    """Names the version of the backend's sources this process loaded (the kernel cache's
    folder name)."""
    return kernel_cache_dir(PACKAGE).name


def shard_task(config: Any, split: str, index: int, digest: str, threads: int) -> bytes:
    """The body of one Ray task or `--jobs` worker: the shard file's bytes, as the one-process run makes them."""
    use_kernel_cache_of_these_sources()  # before the kernels' module is imported in this worker
    if sources_digest() != digest:
        raise RpnnError(f"a datagen worker runs other rpnn sources ({sources_digest()}) than the driver ({digest})",
                        "install the same rpnn backend on every node of the cluster")
    set_threads(threads)
    from ..neural.datagen import encode_shard, generate_shard

    return encode_shard(generate_shard(config, split, index), split)


def connect(ray: Any, address: str) -> bool:
    """Join the Ray cluster at `address` ('auto': the one started on this machine);
    returns whether this call joined it (and so should leave it). A process already in a
    cluster (a test's, a benchmark's) stays in that one."""
    if ray.is_initialized():
        return False
    fix = ("start one with `ray start --head` (docs/cluster.md) and pass its address, or `auto` on one of its "
           "machines")
    try:
        if not address.startswith("ray://"):  # Ray Client addresses are not the cluster's own
            _check_answers(address, fix)
        terminate = signal.getsignal(signal.SIGTERM)
        ray.init(address=address, logging_level="WARNING")
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, terminate)  # ray.init's exits at once; ours cancels (exit 130)
    except (ConnectionError, ValueError, RuntimeError) as exc:
        raise RpnnError(f"cannot join the Ray cluster at '{address}' ({str(exc).splitlines()[0]})", fix) from None
    return True


def _check_answers(address: str, fix: str) -> None:
    """Fail fast where no cluster listens: ray.init retries a dead address for minutes."""
    from ray._private.services import canonicalize_bootstrap_address_or_die  # Ray's reading of auto, RAY_ADDRESS

    gcs = canonicalize_bootstrap_address_or_die(address)
    host, port = gcs.rsplit(":", 1)
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_SECONDS).close()
    except OSError as exc:
        raise RpnnError(f"no Ray cluster answers at {gcs} (--ray {address}: {exc.strerror or exc})",
                        f"{fix}; for a cluster bound to 127.0.0.1 set RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 here "
                        "too") from None


def generate_on_ray(folder: Path, split: str, shards: int, config: Any, address: str,
                    progress: Callable[[int, int], None] | None = None, threads_per_shard: int = 1) -> int:
    """rpnn.neural.datagen.generate with the missing shards as Ray tasks of
    `threads_per_shard` CPUs each; the same files, bit for bit. Returns how many were
    written."""
    from ..neural.datagen import write_config, write_missing_shards

    ray = import_ray()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_config(folder, config)
    return write_missing_shards(folder, shards, progress,
                                lambda _missing: _ray_tasks(ray, address, config, split, threads_per_shard))


@contextmanager
def _ray_tasks(ray: Any, address: str, config: Any, split: str, threads_per_shard: int) -> Iterator[ShardTasks]:
    """Shard tasks on the cluster at `address`, left on leaving if this call joined it."""
    from ..neural.datagen import ShardTasks

    joined = connect(ray, address)
    try:
        task = ray.remote(num_cpus=threads_per_shard, max_retries=RETRIES)(shard_task)
        window = max(1, IN_FLIGHT_PER_CPU * int(ray.cluster_resources().get("CPU", 1)) // threads_per_shard)
        digest = sources_digest()

        def cancel(refs: list[Any]) -> None:
            for ref in refs:
                ray.cancel(ref, force=True)

        yield ShardTasks(window, lambda index: task.remote(config, split, index, digest, threads_per_shard),
                         lambda refs: ray.wait(refs, num_returns=1)[0],
                         lambda ref, index, _in_flight: _result(ray, ref, split, index), cancel)
    finally:
        if joined:
            ray.shutdown()


def _result(ray: Any, ref: Any, split: str, index: int) -> bytes:
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        if isinstance(exc.cause, RpnnError):
            raise exc.cause from None
        raise
    except ray.exceptions.WorkerCrashedError as exc:
        raise RpnnError(f"{split} shard {index}: its Ray worker died (tried {RETRIES + 1} "
                        f"time{'s' if RETRIES else ''}; {str(exc).splitlines()[0]})",
                        "check the workers' memory and logs (`ray logs`); rerun the same command to resume "
                        "(finished shards are kept)") from None
