"""`rpnn datagen --ray` on a 2-CPU Ray cluster that each test module starts on loopback
and ends: the same shards as the local run, resumed, a killed worker's shard retried."""

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from rpnn.cli import main
from rpnn.cluster import ray_datagen
from rpnn.cluster.ray_datagen import generate_on_ray
from rpnn.errors import RpnnError
from rpnn.neural.datagen import DatagenConfig, generate, shard_path

TINY = DatagenConfig(points_per_shard=16, paths_per_point=32, resolution=24, levels=3)
SLOW = DatagenConfig(points_per_shard=48, paths_per_point=512, resolution=24, levels=3)  # seconds per shard
LOOPBACK_ONLY = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",  # Ray's switch for binding to 127.0.0.1 alone
                 "RAY_USAGE_STATS_ENABLED": "0"}


@pytest.fixture(scope="module")
def ray_cluster():
    saved = {name: os.environ.get(name) for name in LOOPBACK_ONLY}
    os.environ.update(LOOPBACK_ONLY)  # read when ray is imported, inherited by its processes
    ray = pytest.importorskip("ray")
    context = ray.init(num_cpus=2, include_dashboard=False, object_store_memory=80 << 20,
                       _node_ip_address="127.0.0.1", logging_level="WARNING")
    assert context.address_info["gcs_address"].startswith("127.0.0.1:")
    yield ray
    ray.shutdown()
    for name, value in saved.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value


def _files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


@pytest.mark.process  # starts a Ray cluster: its processes, ~10 s
def test_ray_shards_equal_the_local_shards_and_finished_ones_are_kept(ray_cluster, tmp_path, capsys):
    generate(tmp_path / "local", "validation", 3, TINY)  # numba's threads over the points; Ray: one per shard
    on_ray = tmp_path / "ray"
    generate(on_ray, "validation", 1, TINY)
    kept = os.stat(shard_path(on_ray, 0))
    seen = []
    assert generate_on_ray(on_ray, "validation", 3, TINY, "auto", lambda done, total: seen.append(done)) == 2
    assert seen == [1, 2, 3]
    for index in range(3):
        assert shard_path(on_ray, index).read_bytes() == shard_path(tmp_path / "local", index).read_bytes()
    assert os.stat(shard_path(on_ray, 0)).st_ino == kept.st_ino  # the finished shard was not rewritten
    assert _files(on_ray) == ["datagen.json", *(shard_path(on_ray, i).name for i in range(3))]
    assert generate_on_ray(on_ray, "validation", 3, TINY, "auto") == 0
    common = ["--points-per-shard", "16", "--paths-per-point", "32", "--resolution", "24"]
    assert main(["datagen", str(tmp_path / "cli"), "--shards", "1", "--ray", "auto", *common]) == 0
    assert '"written": 1' in capsys.readouterr().out


def _running_shard_task() -> int | None:
    """The pid of a Ray worker of this test process running a shard (its title names the task)."""
    for entry in Path("/proc").iterdir():
        try:
            title = (entry / "cmdline").read_bytes()
            if not title.startswith(b"ray::shard_task"):
                continue
            pid = int(entry.name)
            while pid > 1:  # only our own cluster's workers
                pid = int((Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[1])
                if pid == os.getpid():
                    return int(entry.name)
        except (OSError, ValueError, IndexError):
            continue
    return None


def _no_shard_task_running() -> None:
    deadline = time.monotonic() + 30
    while _running_shard_task() is not None:  # e.g. a cancelled task's worker, still being ended
        assert time.monotonic() < deadline, "a shard task outlived its command"
        time.sleep(0.05)


def _kill_a_worker_mid_shard(folder: Path, errors: list) -> tuple[threading.Thread, int]:
    _no_shard_task_running()  # so the task found below is this run's
    driver = threading.Thread(target=lambda: errors.extend(_run_catching(folder)))
    driver.start()
    deadline = time.monotonic() + 60
    while (pid := _running_shard_task()) is None:
        assert time.monotonic() < deadline and driver.is_alive(), "no shard task started"
        time.sleep(0.01)
    assert not shard_path(folder, 0).exists()  # mid-shard: nothing written yet
    os.kill(pid, signal.SIGKILL)
    driver.join(120)
    return driver, pid


def _run_catching(folder: Path) -> list:
    try:
        generate_on_ray(folder, "train", 2, SLOW, "auto")
    except RpnnError as exc:
        return [exc]
    return []


@pytest.mark.faults
def test_a_worker_killed_mid_shard_is_retried_and_leaves_no_partial_shard(ray_cluster, tmp_path, monkeypatch):
    errors: list = []
    monkeypatch.setattr(ray_datagen, "RETRIES", 0)
    _kill_a_worker_mid_shard(tmp_path, errors)
    assert len(errors) == 1 and "its Ray worker died (tried 1 time;" in str(errors[0]) and "rerun" in str(errors[0])
    assert all(name == "datagen.json" or name.startswith("shard_") and not name.startswith(".")
               for name in _files(tmp_path))  # whole shards or none
    monkeypatch.undo()
    for index in range(2):
        shard_path(tmp_path, index).unlink(missing_ok=True)
    _kill_a_worker_mid_shard(tmp_path, errors)
    assert len(errors) == 1  # retried: no new error
    generate(tmp_path / "local", "train", 2, SLOW)
    for index in range(2):
        assert shard_path(tmp_path, index).read_bytes() == shard_path(tmp_path / "local", index).read_bytes()
    assert _files(tmp_path) == ["datagen.json", "local", "shard_00000.safetensors", "shard_00001.safetensors"]


def test_without_ray_the_option_names_the_extra(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` fails as when it is not installed
    assert main(["datagen", str(tmp_path), "--shards", "1", "--ray", "auto"]) == 2
    error = capsys.readouterr().err
    assert "--ray needs Ray, which is not installed" in error and "pip install './backend[cluster]'" in error
    assert not list(tmp_path.glob("shard_*"))


@pytest.mark.process
def test_rpnn_imports_and_runs_without_ray():
    code = ("import sys; sys.modules['ray'] = None\n"
            "import rpnn, rpnn.cli, rpnn.commands, rpnn.neural.train, rpnn.cluster.ray_datagen\n"
            "sys.exit(rpnn.cli.main(['datagen', '--help']))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "--ray ADDRESS" in run.stdout


@pytest.mark.process
def test_an_address_without_a_cluster_fails_fast(tmp_path):
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    started = time.monotonic()
    run = subprocess.run([sys.executable, "-m", "rpnn.cli", "datagen", str(tmp_path / "out"), "--shards", "1",
                          "--ray", f"127.0.0.1:{port}"], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"})
    assert run.returncode == 2 and "no Ray cluster answers at" in run.stderr and "ray start --head" in run.stderr
    assert time.monotonic() - started < 60  # ray.init alone retries for minutes
    assert not list((tmp_path / "out").glob("shard_*"))


@pytest.mark.faults
def test_sigterm_cancels_the_shards_and_exits_130(ray_cluster, tmp_path):
    """The command joins the test's cluster from another process, as on a real cluster."""
    address = ray_cluster.get_runtime_context().gcs_address
    driver = subprocess.Popen([sys.executable, "-m", "rpnn.cli", "datagen", str(tmp_path), "--shards", "50",
                               "--points-per-shard", "48", "--resolution", "24", "--ray", address],
                              stderr=subprocess.PIPE, text=True, env={**os.environ, **LOOPBACK_ONLY})
    deadline = time.monotonic() + 90
    while _running_shard_task() is None:
        assert time.monotonic() < deadline and driver.poll() is None, "no shard task started"
        time.sleep(0.05)
    driver.send_signal(signal.SIGTERM)
    assert driver.wait(30) == 130
    assert "rpnn: cancelled" in driver.stderr.read()
    _no_shard_task_running()  # its tasks were cancelled, not left running
    assert all(not name.startswith(".") for name in _files(tmp_path))


@pytest.mark.process
def test_workers_with_other_sources_are_refused(ray_cluster, tmp_path, monkeypatch):
    """Only the same code makes the same shards: a worker whose rpnn differs stops the run."""
    monkeypatch.setattr(ray_datagen, "sources_digest", lambda: "numba-0000000000000000")  # the driver's, here
    with pytest.raises(RpnnError, match="a datagen worker runs other rpnn sources .* than the driver "
                                        r"\(numba-0000000000000000\)") as error:
        generate_on_ray(tmp_path, "train", 1, TINY, "auto")
    assert "install the same rpnn backend on every node" in str(error.value)
    assert not list(tmp_path.glob("shard_*"))
