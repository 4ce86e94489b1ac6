# The two commands of the README. Both build .venv on first use.
PY ?= python3
VENV := .venv
export MUJOCO_GL ?= egl
# Write bytecode even where the environment says not to: every service, worker and CLI process
# a run starts would otherwise compile Dexlab's modules again (0.15 CPU-s a process).
unexport PYTHONDONTWRITEBYTECODE
PACKAGES := schemas methods scenes bus workers orchestrator services client dexlab bench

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
	$(VENV)/bin/python -m compileall -q $(PACKAGES)
	$(VENV)/bin/pytest -q -n $(TEST_WORKERS) --dist worksteal

lint: install  ## ruff, and the packages' layering contracts (pyproject.toml's import-linter)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports --no-cache
