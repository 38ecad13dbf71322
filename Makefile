# boundary_learn — the two commands of the README quick start:
#   make demo   create/update .venv with the pinned stack, run the end-to-end demo on the bundled Franka
#   make test   create/update .venv with the pinned stack, run the whole test suite (lint + types + tests)
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.boundary-learn-installed
DEMO_OUT ?= demo_out

.PHONY: demo test test-fast test-slow lint typecheck install clean

$(STAMP): pyproject.toml requirements/constraints.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -c requirements/constraints.txt -e '.[dev,ray]'
	@touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/boundary-learn demo --out $(DEMO_OUT)

lint: $(STAMP)
	$(VENV)/bin/ruff check boundary_learn cli tests tools
	$(VENV)/bin/mypy

typecheck: lint

test-fast: $(STAMP)
	$(PY) -m pytest -q

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

# The whole suite: lint, types, the fast tests, then the slow ones.
test: $(STAMP) lint
	$(PY) -m pytest -q -m "slow or not slow"

clean:
	rm -rf $(DEMO_OUT) .pytest_cache .mypy_cache .ruff_cache
