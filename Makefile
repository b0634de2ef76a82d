# Quick start: `make demo` and `make test`; each creates .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
STAMP_TEST := $(VENV)/.installed-test
# a hung suite is interrupted after 30 min (it takes about 10): pytest then prints the
# failures so far and the summary instead of CI killing it silently (coreutils' timeout;
# without it, e.g. on macOS, the suite runs unbounded)
TIMEOUT := $(shell command -v timeout >/dev/null 2>&1 && echo timeout -s INT -k 60 1800)

.PHONY: demo test lint format bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(STAMP_TEST): $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

demo: $(STAMP)
	MPLBACKEND=Agg $(BIN)/epihome reproduce --only full --out runs/demo

test: $(STAMP_TEST)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	MPLBACKEND=Agg $(TIMEOUT) $(BIN)/python -m pytest -q -n auto --durations=15

lint: $(STAMP_TEST)
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

format: $(STAMP_TEST)
	$(BIN)/ruff format . && $(BIN)/ruff check --fix .

bench: $(STAMP)
	$(BIN)/python benchmarks/batch_sim.py
	$(BIN)/python benchmarks/estimators.py

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info .pytest_cache .ruff_cache
