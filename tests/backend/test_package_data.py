"""The shipped models travel as package data: a wheel built from backend/ holds them all.
(`make check-install` renders with such an installation.)"""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from rpnn.neural.catalogue import shipped_models

pytestmark = pytest.mark.process

BACKEND = Path(__file__).resolve().parents[2] / "backend"


def test_the_wheel_holds_every_shipped_model_and_its_description(tmp_path):
    # Built from a copy: building in place would leave build/ and egg-info in the checkout.
    source = tmp_path / "backend"
    shutil.copytree(BACKEND, source, ignore=shutil.ignore_patterns("__pycache__", "build", "*.egg-info"))
    out = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(tmp_path / "dist"),
                          str(source)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    (wheel,) = (tmp_path / "dist").glob("rpnn_backend-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        sizes = {info.filename: info.file_size for info in archive.infolist()}
    models = [path for _, _, path in shipped_models()]
    assert len(models) == 6  # five albedo-0.99 models and the general one
    for model in models:
        for path in (model, model.with_suffix(".json")):
            assert sizes.get(f"rpnn/neural/models/{path.name}") == path.stat().st_size, path.name
