# tendonplan: `make demo` runs the main job, `make test` runs the suite.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-test
# The suite runs on two processes, whole files to each (their module fixtures are built once).
TEST_WORKERS ?= 2

.PHONY: install demo test lint clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@ $(VENV)/.installed

install: $(VENV)/.installed

# The IK → plan → time → check walk-through, then the main job on the built-in 10 m rect
# (two cables, the demo preset's coarse carrier grid; the full default takes far longer) on two
# local Dask workers (the same plan as in one process, ~30 s sooner on 2 cores).
demo: $(VENV)/.installed
	$(BIN)/tendonplan demo -o out/demo
	$(BIN)/tendonplan inspect --preset demo --cables L3-C,L2-B --workers 2 -o out/inspect

test: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks

clean:
	rm -rf $(VENV) out
