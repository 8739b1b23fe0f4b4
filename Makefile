# The two commands a new user runs: `make demo` and `make test`.
# Both create .venv when it is missing and install everything into it.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_DIR ?= demo-out

export RERUN_ANALYTICS := 0
export OMP_NUM_THREADS ?= 1

.PHONY: demo test lint typecheck unit setup clean benchmarks

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# torch goes first, pinned to the CPU build (pip takes it from this machine's disk);
# nothing below may then pull a CUDA build. constraints.txt pins what goldens were made with.
$(STAMP): $(BIN)/python pyproject.toml constraints.txt
	$(BIN)/python -m pip install --quiet "torch==2.13.0" -c constraints.txt
	$(BIN)/python -m pip install --quiet -e ".[dev]" -c constraints.txt
	-$(BIN)/rerun analytics disable >/dev/null 2>&1
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/grasplog demo --out $(DEMO_DIR)

lint: $(STAMP)
	$(BIN)/ruff check grasplog tests benchmarks
	$(BIN)/ruff format --check grasplog tests benchmarks

typecheck: $(STAMP)
	$(BIN)/mypy

unit: $(STAMP)
	$(BIN)/python -m pytest -q

test: lint typecheck unit

benchmarks: $(STAMP)
	for b in benchmarks/*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) $(DEMO_DIR) .mypy_cache .ruff_cache
