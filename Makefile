# C3DM Lab. `make test` and `make serve` set everything up on a fresh machine.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test lint serve bench clean

$(BIN)/python:
	@command -v $(PY) >/dev/null 2>&1 || { echo "error: $(PY) not found (Python 3.11 is required)"; exit 1; }
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install -q -e ".[test]"
	@touch $(STAMP)

install: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .

test: $(STAMP)
	$(BIN)/ruff check .
	MUJOCO_GL=egl $(BIN)/python -m pytest

serve: $(STAMP)
	@echo "c3dm serve: not yet — the coordinator lands with the service issue."

bench: $(STAMP)
	$(BIN)/c3dm bench synthetic --quick --json

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
