# mospa: two commands a new user needs.
#   make demo   create the venv, install, run the main job on the built-in synthetic data
#   make test   create the venv if needed, run the test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DEMO_OUT ?= outputs/demo

.PHONY: venv chromium test test-fast bench demo clean

# The packages are installed by uv (from PyPI, into the venv; a third of pip's time), and
# byte-compiled at install as pip does; a local wheel folder that pip is pointed at
# (PIP_FIND_LINKS, where torch's CPU wheel may sit) is handed to uv too. pip stays in the venv.
# mospa.data.audio.warm compiles librosa's numba kernels once, in one process, before anything
# runs in parallel (two processes compiling them at once can tear their cache).
UV := $(BIN)/uv pip install --quiet --python $(BIN)/python --compile-bytecode \
	$(if $(PIP_FIND_LINKS),--find-links $(PIP_FIND_LINKS))
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet uv==0.13.15
	$(UV) torch==2.13.0
	$(UV) -e '.[dev,live,hrtf]'
	$(BIN)/python -m mospa.data.audio.warm
	touch $(STAMP)

venv: $(STAMP)

# The report's test opens it in a headless Chromium, and the KEMAR tests need PortAudio (the
# hrtf extra's slab imports sounddevice): installed with apt where there is apt and root;
# anywhere else nothing is installed and those tests are skipped.
chromium:
	@command -v chromium >/dev/null || (command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ] && \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) || \
	  echo "chromium not installed: the browser test of mospa report will be skipped"
	@ldconfig -p 2>/dev/null | grep -q libportaudio.so || (command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ] && \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libportaudio2) || \
	  echo "libportaudio2 not installed: the KEMAR (mospa[hrtf]) tests will be skipped"

# Two workers (pytest-xdist; CI has 2 cores). pyproject's addopts add --dist loadgroup: a
# module's tests that share a module-scoped fixture run on one worker, the longest first
# (tests/conftest.py orders them).
XDIST := -n 2

test: venv chromium
	$(BIN)/python -m pytest -q $(XDIST)

# The fast subset: everything but the end-to-end runs marked slow.
test-fast: venv
	$(BIN)/python -m pytest -q $(XDIST) -m "not slow"

bench: venv
	$(BIN)/python benchmarks/features.py
	$(BIN)/python benchmarks/train_step.py
	$(BIN)/python benchmarks/eval.py
	$(BIN)/python benchmarks/render.py
	$(BIN)/python benchmarks/baselines.py
	$(BIN)/python benchmarks/learning.py --steps 495 --models mospa,edge
	$(BIN)/python benchmarks/live.py

demo: venv
	$(BIN)/mospa demo --out $(DEMO_OUT)

clean:
	rm -rf $(VENV) outputs .pytest_cache
