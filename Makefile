# Two entry points (README): `make demo` and `make test`.  Both create .venv on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo thesis test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[test]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m sitl.mission_demo --out out/demo

thesis: $(STAMP)
	$(BIN)/python -m sitl.demo --out out/thesis

test: $(STAMP)
	$(BIN)/ruff check sitl autopilot gcs_tools tests bench
	$(BIN)/python -m pytest -q -m "not slow" $(PYTEST_ARGS)

bench: $(STAMP)
	$(BIN)/python bench/plant.py

clean:
	rm -rf $(VENV) out .pytest_cache
