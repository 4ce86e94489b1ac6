# The two commands of the README. Both build .venv on first use.
PY ?= python3
VENV := .venv
export MUJOCO_GL ?= egl

$(VENV)/.installed: pyproject.toml
	$(PY) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -e '.[dev,bench]'
	touch $@

.PHONY: install demo test lint
install: $(VENV)/.installed

demo: install  ## learn a small ES table on the embedded stack (router, SQLite, N workers)
	$(VENV)/bin/dexlab demo

TEST_WORKERS ?= 3
test: install  ## the whole test suite, on TEST_WORKERS processes (each test has its own ports)
	$(VENV)/bin/pytest -q -n $(TEST_WORKERS) --dist worksteal

lint: install  ## ruff, and the packages' layering contracts (pyproject.toml's import-linter)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports --no-cache
