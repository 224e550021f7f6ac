# The two commands a new user runs (see README.md): `make demo` and `make test`.
# Each sets itself up: a virtual environment in .venv, installed with the tested
# versions pinned in constraints.txt.

VENV ?= .venv
PYTHON ?= python3
BIN := $(VENV)/bin

.PHONY: setup demo demo-hopper test lint checks clean-demo

$(VENV)/.installed: pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -c constraints.txt -e ".[test]"
	touch $@

setup: $(VENV)/.installed

demo: $(VENV)/.installed
	PATH="$(CURDIR)/$(BIN):$$PATH" bash scripts/demo.sh

demo-hopper: $(VENV)/.installed
	PATH="$(CURDIR)/$(BIN):$$PATH" bash scripts/demo-hopper.sh

test: $(VENV)/.installed
	$(BIN)/python -m pytest -n 2 --durations=15

lint: checks
	$(BIN)/pip install --quiet -c constraints.txt ruff
	$(BIN)/ruff check rehearsal_data cli tests benchmarks
	$(BIN)/ruff format --check rehearsal_data cli tests benchmarks

# The checks that keep the architecture (docs/architecture.md): types, and the wings'
# import contracts (pyproject.toml [tool.mypy], [tool.importlinter]). CI runs them too.
checks: $(VENV)/.installed
	$(BIN)/mypy
	$(BIN)/lint-imports

clean-demo:
	rm -rf demo demo.prev demo-hopper demo-hopper.prev
