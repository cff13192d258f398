import sys
from pathlib import Path

import pytest

from rpnn.process import use_kernel_cache_of_these_sources

sys.path.insert(0, str(Path(__file__).parent))
use_kernel_cache_of_these_sources()  # as the CLI does, before any test imports kernels

BLENDER_TESTS = Path(__file__).parent / "blender"

# The slow tiers; `make test-fast` deselects them, `make test` runs everything.
MARKERS = {
    "blender": "runs headless Blender (the bpy wheel) in a subprocess",
    "bench": "runs a benchmark command end to end",
    "train": "generates training data and trains a network end to end",
    "faults": "signals, kills, write faults and Hypothesis examples against running renders",
    "process": "checks process set-up in fresh Python processes or builds the wheel (seconds each)",
}


def pytest_configure(config: pytest.Config) -> None:
    for name, meaning in MARKERS.items():
        config.addinivalue_line("markers", f"{name}: {meaning}")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if BLENDER_TESTS in Path(item.fspath).parents:
            item.add_marker(pytest.mark.blender)
