# The two commands a newcomer needs: `make demo` and `make test`. Both set up on first use.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.occ4m-setup
SETUP_INPUTS := scripts/setup.sh scripts/setup_system.sh $(wildcard scripts/setup_system.d/*.sh) \
                requirements-dev.txt pyproject.toml schemas/pyproject.toml $(wildcard services/*/pyproject.toml)

.PHONY: setup demo test lint typecheck contracts pytest bench clean

setup: $(STAMP)

$(STAMP): $(SETUP_INPUTS)
	bash scripts/setup.sh
	touch $@

demo: $(STAMP)
	$(PY) -m occ4m.demo

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

typecheck: $(STAMP)
	$(VENV)/bin/mypy

# which part may import which: leaves never import each other, integrators sit on top ([tool.importlinter])
contracts: $(STAMP)
	$(VENV)/bin/lint-imports --no-cache --no-logo

pytest: $(STAMP)
	$(VENV)/bin/pytest $(PYTEST_ARGS)

test: lint typecheck contracts pytest

bench: $(STAMP)
	$(PY) bench/run.py

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache
