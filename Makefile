# Two commands do all set-up on a fresh machine:
#   make demo   render the bundled sample cloud headless through the Blender add-on,
#               writing out/demo.exr and out/demo.png
#   make test   run the test suite (make test-fast: without the slow tiers)
# Both create or reuse the virtual environment .venv (Python 3.11, pinned versions).
# `make check-install` (run by CI) installs backend/ non-editable into a fresh venv outside
# the checkout and renders the sample scene with it: a backend host without the repository.

PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

BL_EXT = $(VENV)/lib/python3.11/site-packages/bpy/5.0/scripts/addons_core/bl_pkg/cli/blender_ext.py

.PHONY: venv demo test test-fast check-install bench-pt bench-rpnn models extension clean

venv: $(STAMP)

$(STAMP): requirements.txt backend/pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found; install Python 3.11 (bpy 5.0.1 needs it)"; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip==24.3.1
	$(BIN)/python -m pip install --quiet -r requirements.txt
	$(BIN)/python -m pip install --quiet --no-deps -e backend
	touch $(STAMP)

# `make demo DEMO_METHOD=path_trace DEMO_SAMPLES=256` renders the reference instead.
DEMO_METHOD ?= rpnn
DEMO_SAMPLES ?= 16

demo: $(STAMP)
	mkdir -p out
	$(BIN)/python samples/make_demo_blend.py out/demo.blend
	RPNN_BACKEND="$(CURDIR)/$(BIN)/rpnn" $(BIN)/python samples/render_rpnn.py --blend out/demo.blend \
		--method $(DEMO_METHOD) --samples $(DEMO_SAMPLES) --output out/demo.exr --preview out/demo.png

extension: $(STAMP)
	mkdir -p out/extension
	$(BIN)/python $(BL_EXT) validate .
	$(BIN)/python $(BL_EXT) build --source-dir . --output-dir out/extension

# --rootdir: the checkout's own __init__.py (the extension's entry point) would make
# pytest import the checkout as a package, which fails when its folder name is not
# a Python identifier (a clone into ci-clone/, say).
test: $(STAMP)
	$(BIN)/python -m pytest -q --rootdir=tests tests

# Everything but the slow tiers (markers in tests/conftest.py).
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q --rootdir=tests -m "not blender and not bench and not train and not faults and not process" tests

check-install:
	PYTHON=$(PYTHON) bash .ci/check-install

bench-pt: $(STAMP)
	$(BIN)/rpnn bench pt --out out/bench-pt

bench-rpnn: $(STAMP)
	$(BIN)/rpnn bench rpnn --out out/bench-rpnn

# Regenerate the training data and retrain the shipped general model into
# backend/rpnn/neural/models (resumable; the hours are in backend/rpnn/neural/models/README.md);
# `make models PRESET=legacy` the five albedo-0.99 models.
PRESET ?= general

models: $(STAMP)
	PRESET=$(PRESET) RPNN=$(BIN)/rpnn bash samples/train_models.sh

clean:
	rm -rf $(VENV) out
