# Two commands do all the set-up on a fresh machine:
#   make demo   - the end-to-end demo on synthetic data (writes demo_out/)
#   make test   - the test suite
# Both create .venv, install torch 2.13.0 (CPU) first and then the project.

PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test test-all lint demo bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/pytest -q

test-all: $(STAMP)
	$(BIN)/pytest -m ''

lint: $(STAMP)
	$(BIN)/ruff check --no-cache .

demo: $(STAMP)
	$(BIN)/robo-abc demo --out demo_out

bench: $(STAMP)
	$(BIN)/python benchmarks/retrieval.py
	$(BIN)/python benchmarks/synth.py
	$(BIN)/python benchmarks/extraction.py
	$(BIN)/python benchmarks/affordance.py
	$(BIN)/python benchmarks/grasp.py
	$(BIN)/python benchmarks/api_load.py
	$(BIN)/python benchmarks/flows.py
	$(BIN)/python benchmarks/long_recording.py

clean:
	rm -rf $(VENV) demo_out benchmarks/work .pytest_cache .ruff_cache
