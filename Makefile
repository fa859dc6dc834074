# PermWeb: `make run` serves the built-in head at http://127.0.0.1:8000, `make test` runs every test.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: run test bench report bench-all bench-peers bench-viewer install clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[test,dist,browser]"
	touch $(STAMP)

install: $(STAMP)

# VTK for the peer benchmark (and its smoke test, part of make test)
BENCH_STAMP := $(VENV)/.bench-installed
$(BENCH_STAMP): $(STAMP) pyproject.toml
	$(PY) -m pip install -q -e ".[bench]"
	touch $(BENCH_STAMP)

# Debian's chromium for the Playwright browser tests (installed when running as root, as CI
# does; without it they fail under CI=true and say they were skipped, and why, elsewhere).
CHROMIUM := /usr/bin/chromium
$(CHROMIUM):
	@if [ "$$(id -u)" = 0 ]; then \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
	  || echo "could not install chromium: the browser tests will fail under CI=true, skip elsewhere"; \
	else echo "not root: install Debian's chromium for the browser tests"; fi

run: $(STAMP)
	$(VENV)/bin/permweb serve

# numba's cache filled in two processes (tests/prewarm.py), the whole suite, then the
# JIT-free pass of the kernels on small volumes.
# pytest's exit code 5 (no tests collected) is a failure like any other non-zero code.
test: $(STAMP) $(BENCH_STAMP) $(CHROMIUM)
	$(PY) -m tests.prewarm
	$(PY) -m pytest -q -p no:cacheprovider --durations=25
	NUMBA_DISABLE_JIT=1 $(PY) -m pytest -q -p no:cacheprovider -m nojit tests/renderer

bench: $(STAMP)
	$(PY) bench/bench_core.py

# Regenerates docs/accuracy.md and its plots from scratch (3-4 minutes here, at most ~10; QUICK=1 for a ~1 minute run).
report: $(STAMP)
	$(PY) -m bench.report $(if $(QUICK),--quick)

# The viewer's stream under a dragging user (issue 12): frames/s, latency, drops, refine time;
# rewrites the "Interactive viewer" section of docs/performance.md (a few minutes: calibrations).
bench-viewer: $(STAMP)
	$(PY) bench/bench_viewer.py --write-docs

# Every benchmark, full size (their tables go to stdout).
bench-all: $(STAMP)
	$(PY) bench/bench_core.py
	$(PY) bench/bench_octree.py
	$(PY) bench/bench_mimd.py

# The peer benchmark (issue 9): PermWeb against VTK's CPU ray caster and VolPack's shear-warp in
# one run; refreshes the peers section of docs/performance.md (QUICK=1: 32^3 smoke run; SCENES="sl256 ct"
# selects rows; SERVICE=0 skips the X-Render-Ms column). Installs the bench extra (vtk) and, as root, Debian's VolPack.
VOLPACK_H := /usr/include/volpack.h
$(VOLPACK_H):
	@if [ "$$(id -u)" = 0 ]; then \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libvolpack1 libvolpack1-dev >/dev/null) \
	  || echo "could not install VolPack: the benchmark runs without it"; \
	else echo "not root: install libvolpack1-dev for the VolPack columns"; fi

bench-peers: $(BENCH_STAMP) $(VOLPACK_H)
	$(PY) -m bench.peers.run $(if $(QUICK),--quick) $(if $(SCENES),--scenes $(SCENES)) $(if $(filter 0,$(SERVICE)),,--service)

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
