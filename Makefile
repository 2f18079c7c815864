# Two commands do all the set-up on a fresh machine:
#   make demo   - the end-to-end demo on synthetic data (writes demo_out/)
#   make test   - the test suite
# Both create .venv, install torch 2.13.0 (CPU) first and then the project,
# at the exact versions of constraints.txt (refresh them with `make lock`).

PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test test-all lint demo bench bench-status bench-stale clean lock wheel-smoke browser-deps

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[dev,rerun]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/pytest -q

test-all: $(STAMP)
	$(BIN)/pytest -m ''

lint: $(STAMP)
	$(BIN)/ruff check --no-cache .
	$(BIN)/python tools/check_imports.py

# Debian's chromium and chromium-driver (/usr/bin/chromium, /usr/bin/chromedriver): the memory browser's
# test drives the page in a real headless browser (tests/api/test_browser.py skips without them). Root or sudo.
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
browser-deps:
	$(SUDO) apt-get update
	$(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y chromium chromium-driver

# The wheel, installed (not editable) into a fresh venv, on a small store: what a user of `pip install` gets.
wheel-smoke: $(STAMP)
	bash tools/wheel_smoke.sh $(PYTHON) $(BIN)/python

# Newest versions pyproject.toml allows, frozen into constraints.txt (then run `make test` and commit).
lock:
	rm -rf .lock-venv
	$(PYTHON) -m venv .lock-venv
	.lock-venv/bin/python -m pip install -q --upgrade pip
	.lock-venv/bin/python -m pip install -q torch==2.13.0
	.lock-venv/bin/python -m pip install -q -e '.[dev,rerun]'
	.lock-venv/bin/pip freeze --exclude-editable > .lock-freeze.txt
	{ sed -n '1,2p' constraints.txt; sed 's/^torch==\([0-9.]*\)+cpu$$/torch==\1/' .lock-freeze.txt; } > constraints.txt.new
	mv constraints.txt.new constraints.txt
	rm -f .lock-freeze.txt
	rm -rf .lock-venv

demo: $(STAMP)
	$(BIN)/robo-abc demo --out demo_out

# Every benchmark with the settings the README headlines (tuning seed 0, held-out seed 1 where there is one;
# the affordance benchmark also tunes on seeds 3 and 4);
# each results file records its commit, its seed and the project code its run loaded (tools/bench_run.py). Hours on 2 cores.
bench: $(STAMP)
	$(BIN)/python tools/bench_run.py benchmarks/retrieval.py --sizes 100000,1000000  # the README headlines 1M (the default sizes are a quick check)
	$(BIN)/python tools/bench_run.py benchmarks/store.py
	$(BIN)/python tools/bench_run.py benchmarks/synth.py
	$(BIN)/python tools/bench_run.py benchmarks/encoders.py --seed 1
	$(BIN)/python tools/bench_run.py benchmarks/encoders.py --seed 0 --name encoders_seed0
	$(BIN)/python tools/bench_run.py benchmarks/correspondence.py --seed 1
	$(BIN)/python tools/bench_run.py benchmarks/correspondence.py --seed 0 --name correspondence_seed0
	$(BIN)/python tools/bench_run.py benchmarks/detector.py --seed 1 --per-category 6  # held out: the 72 clips of extraction seed 1
	$(BIN)/python tools/bench_run.py benchmarks/detector.py --seed 0 --name detector_seed0
	$(BIN)/python tools/bench_run.py benchmarks/extraction.py --compare-previous
	$(BIN)/python tools/bench_run.py benchmarks/extraction.py --seed 1 --per-category 6 --detectors jsonl hoa --compare-previous --name extraction_seed1
	$(BIN)/python tools/bench_run.py benchmarks/extraction.py --seed 1 --per-category 6 --detectors builtin --name extraction_seed1_builtin
	$(BIN)/python tools/bench_run.py benchmarks/object_support.py  # where the built-in hit rate is lost: the object's mask in F_c (ORACLE row)
	$(BIN)/python tools/bench_run.py benchmarks/object_support.py --seed 1 --per-category 6 --name object_support_seed1  # the same on the held-out clips
	$(BIN)/python tools/bench_run.py benchmarks/object_support.py --detector jsonl --name object_support_jsonl  # with the clips' own boxes
	$(BIN)/python tools/bench_run.py benchmarks/affordance.py --seed 1 --scenes 10  # held out: twice the scenes of a tuning seed
	$(BIN)/python tools/bench_run.py benchmarks/affordance.py --seed 0
	$(BIN)/python tools/bench_run.py benchmarks/affordance.py --seed 3  # more tuning seeds: the query's selection rule
	$(BIN)/python tools/bench_run.py benchmarks/affordance.py --seed 4
	$(BIN)/python tools/bench_run.py benchmarks/selection.py  # the query's selection rule and k, on the tuning seeds 0 3 4
	$(BIN)/python tools/bench_run.py benchmarks/grasp.py --clips-per-category 3 --seed 1
	$(BIN)/python tools/bench_run.py benchmarks/grasp.py --clips-per-category 3 --seed 0 --name grasp_seed0
	$(BIN)/python tools/bench_run.py benchmarks/dift_cache.py
	$(BIN)/python tools/bench_run.py benchmarks/api_load.py
	$(BIN)/python tools/bench_run.py benchmarks/flows.py
	$(BIN)/python tools/bench_run.py benchmarks/long_recording.py

# Which results files still describe the code (the commit each names against HEAD, over the files each benchmark reaches; comment-only edits aside)
bench-status:
	$(PYTHON) tools/bench_status.py

# Rerun only the results files bench-status lists as stale (each file's recorded command; older files: see bench).
# JOBS=2 runs two at a time (never two sharing a scratch folder), then the timing benchmarks one by one, alone
JOBS ?= 1
bench-stale: $(STAMP)
	$(BIN)/python tools/bench_status.py --rerun --jobs $(JOBS)

clean:
	rm -rf $(VENV) demo_out benchmarks/work .pytest_cache .ruff_cache dist build
