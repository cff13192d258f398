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
