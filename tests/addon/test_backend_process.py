"""The add-on's backend process wrapper (pure Python): progress, errors, cancel."""

import sys
import time

import pytest

from rpnn_addon.backend import BackendError, BackendProcess, backend_command


def _script(tmp_path, body):
    path = tmp_path / "fake_backend.py"
    path.write_text(body)
    return [sys.executable, str(path)]


def test_progress_lines_are_parsed_and_errors_extracted(tmp_path):
    command = _script(tmp_path, """
import json, sys
for i in range(1, 5):
    print(json.dumps({"progress": i / 4, "stage": "tracing"}), file=sys.stderr, flush=True)
print("rpnn: error: volumes[0].vdb: file missing\\n  fix: check the path", file=sys.stderr)
sys.exit(2)
""")
    process = BackendProcess(command)
    assert process.wait() == 2
    assert process.progress.fraction == 1.0 and process.progress.stage == "tracing"
    assert process.error_message() == "volumes[0].vdb: file missing\n  fix: check the path"


def test_cancel_ends_the_process(tmp_path):
    process = BackendProcess(_script(tmp_path, "import time\nwhile True: time.sleep(0.1)\n"))
    time.sleep(0.3)
    assert process.poll() is None
    started = time.monotonic()
    process.cancel()
    assert process.poll() is not None and time.monotonic() - started < 10


def test_environment_overrides_the_preference(monkeypatch, tmp_path):
    monkeypatch.setenv("RPNN_BACKEND", sys.executable + " -m rpnn.cli")
    assert backend_command("does-not-exist") == [sys.executable, "-m", "rpnn.cli"]
    monkeypatch.setenv("RPNN_BACKEND", str(tmp_path / "missing"))
    with pytest.raises(BackendError, match="was not found"):
        backend_command("rpnn")


def test_server_answers_requests_in_one_process_and_cancel_ends_it(tmp_path):
    from rpnn_addon.backend import BackendServer

    script = _script(tmp_path, """
import json, os, sys, time
for line in sys.stdin:
    argv = json.loads(line)
    if argv == ["hang"]:
        while True: time.sleep(0.1)
    print(json.dumps({"progress": 0.5, "stage": "tracing"}), file=sys.stderr, flush=True)
    print(json.dumps({"output": argv[0], "pid": os.getpid()} if argv[0] != "bad" else {"error": "bad scene"}),
          flush=True)
""")
    server = BackendServer(script)  # runs `script serve`
    replies = []
    for request in (["a"], ["bad"], ["b"]):
        server.submit(request)
        deadline = time.monotonic() + 10
        while server.reply() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        replies.append(server.reply())
    assert replies[0]["output"] == "a" and replies[1] == {"error": "bad scene"} and replies[2]["output"] == "b"
    assert replies[0]["pid"] == replies[2]["pid"] and server.progress.stage == "tracing"
    server.submit(["hang"])
    time.sleep(0.3)
    assert server.reply() is None and server.poll() is None
    server.cancel()
    assert server.poll() is not None


def test_a_cancel_removes_what_a_killed_backend_left_beside_its_output(tmp_path):
    # A backend that ignores SIGTERM is killed after 10 s, so rpnn.atomic's cleanup never runs.
    output = tmp_path / "out.exr"
    process = BackendProcess(_script(tmp_path, """
import os, signal, sys, time
from pathlib import Path
signal.signal(signal.SIGTERM, signal.SIG_IGN)
Path(sys.argv[1]).with_name(f".out.exr.{os.getpid()}.tmp").touch()
print("ready", flush=True)
time.sleep(60)
""") + [str(output)])
    while not process.stdout:
        time.sleep(0.05)
    other = tmp_path / ".out.exr.1.tmp"  # another process's temporary is not ours to remove
    other.touch()
    process.cancel([output])
    assert sorted(p.name for p in tmp_path.iterdir() if p.suffix == ".tmp") == [other.name]
