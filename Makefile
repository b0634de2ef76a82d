# Quick start: `make demo` and `make test`; each creates .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
STAMP_TEST := $(VENV)/.installed-test
# The exact versions the suite passed with (pip freeze of a passing `make test-latest`):
# demo and test install them as constraints; `pip install .` keeps pyproject's ranges.
LOCK := requirements/lock.txt
LATEST := .venv-latest
# a hung suite is interrupted after 30 min (it takes about 8): pytest then prints the
# failures so far and the summary instead of CI killing it silently (coreutils' timeout;
# without it, e.g. on macOS, the suite runs unbounded)
TIMEOUT := $(shell command -v timeout >/dev/null 2>&1 && echo timeout -s INT -k 60 1800)
# worksteal: a worker that runs out takes tests queued on the other, so the run does not end
# on one worker's queue (the longest tests are also started first: tests/conftest.py)
PYTEST_ARGS := -q -n auto --dist worksteal --durations=15

.PHONY: demo test test-latest lock lint format bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml $(LOCK)
	$(BIN)/python -m pip install --quiet -c $(LOCK) -e .
	touch $@

$(STAMP_TEST): $(STAMP)
	$(BIN)/python -m pip install --quiet -c $(LOCK) -e '.[test]'
	touch $@

demo: $(STAMP)
	MPLBACKEND=Agg $(BIN)/epihome reproduce --only full --out runs/demo

test: $(STAMP_TEST)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	MPLBACKEND=Agg $(TIMEOUT) $(BIN)/python -m pytest $(PYTEST_ARGS)

# The newest versions pip resolves today, in a venv of their own, and the whole suite on them:
# run it before `make lock`, and whenever a dependency's new release is suspected.
test-latest:
	rm -rf $(LATEST)
	$(PYTHON) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install --quiet --upgrade pip
	$(LATEST)/bin/python -m pip install --quiet --upgrade --upgrade-strategy eager -e '.[test]'
	$(LATEST)/bin/ruff check .
	$(LATEST)/bin/ruff format --check .
	MPLBACKEND=Agg $(TIMEOUT) $(LATEST)/bin/python -m pytest $(PYTEST_ARGS)

# Refresh the lock: the newest versions, the suite passing on them, then their exact pins.
lock: test-latest
	$(LATEST)/bin/python requirements/write_lock.py $(LOCK)

lint: $(STAMP_TEST)
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

format: $(STAMP_TEST)
	$(BIN)/ruff format . && $(BIN)/ruff check --fix .

bench: $(STAMP)
	$(BIN)/python benchmarks/batch_sim.py
	$(BIN)/python benchmarks/estimators.py

clean:
	rm -rf $(VENV) $(LATEST) build *.egg-info src/*.egg-info .pytest_cache .ruff_cache
