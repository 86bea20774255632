PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin

.PHONY: venv demo test lint reproduce

$(BIN)/trajpred: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $(BIN)/trajpred

venv: $(BIN)/trajpred

demo: venv
	$(BIN)/trajpred reproduce --quick --out out/demo

test: venv
	MUJOCO_GL=$${MUJOCO_GL:-osmesa} $(BIN)/pytest -x -q tests

lint: venv
	$(BIN)/ruff check .
