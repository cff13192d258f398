# Two commands do all set-up on a fresh machine:
#   make demo   render the bundled sample cloud, writing out/demo.exr and out/demo.png
#   make test   run the test suite
# Both create or reuse the virtual environment .venv (Python 3.11, pinned versions).

PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv demo test bench-pt clean

venv: $(STAMP)

$(STAMP): requirements.txt backend/pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found; install Python 3.11 (bpy 5.0.1 needs it)"; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip==24.3.1
	$(BIN)/python -m pip install --quiet -r requirements.txt
	$(BIN)/python -m pip install --quiet --no-deps -e backend
	touch $(STAMP)

demo: $(STAMP)
	mkdir -p out
	$(BIN)/rpnn render samples/scenes/cumulus.json -o out/demo.exr --preview out/demo.png

test: $(STAMP)
	$(BIN)/python -m pytest -q tests

bench-pt: $(STAMP)
	$(BIN)/rpnn bench pt --out out/bench-pt

clean:
	rm -rf $(VENV) out
