# walt: `make install`, `make test`, `make lint`, `make run` (see README.md)
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# The CPU build of torch; GPU users pass their own, e.g. `make install TORCH_SPEC="torch==2.13.0"`
# with pip pointed at the index of their CUDA version (PIP_INDEX_URL / PIP_EXTRA_INDEX_URL).
TORCH_SPEC ?= torch==2.13.0
PYTEST_ARGS ?=
PYTEST_WORKERS ?= 2   # test processes (pytest-xdist); 0 runs the suite in this process

.PHONY: help install test lint format run clean

help:  ## list the targets
	@grep -E '^[a-z]+:.*## ' $(MAKEFILE_LIST) | sed 's/:.*## /\t/'

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet "$(TORCH_SPEC)"
	$(BIN)/python -m pip install --quiet -e ".[dev,sweep,wandb,mlflow]"
	touch $@

install: $(VENV)/.installed  ## make .venv: torch first, then walt (editable) with the dev tools

test: install  ## run the whole test suite (DDP tests included), slowest durations last
	$(BIN)/python -m pytest -n $(PYTEST_WORKERS) --durations=15 $(PYTEST_ARGS)

lint: install  ## ruff
	$(BIN)/ruff check src tests experiments
	$(BIN)/ruff format --check src tests experiments

format: install  ## ruff format + autofix
	$(BIN)/ruff format src tests experiments
	$(BIN)/ruff check --fix src tests experiments

run: install  ## set up and run the main job on the embedded default (experiment=walt); prints where results are
	$(BIN)/walt-train experiment=walt $(RUN_ARGS)

clean:  ## remove the venv and caches (not walt-outputs/)
	rm -rf $(VENV) .pytest_cache .ruff_cache build dist
