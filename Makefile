PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
# pip extras of the venv; CI adds ray (the Ray backend's tests)
EXTRAS ?= dev

.PHONY: venv demo quick test lint

$(BIN)/trajpred: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/pip install -q -e '.[$(EXTRAS)]'
	touch $(BIN)/trajpred

venv: $(BIN)/trajpred

demo: venv
	$(BIN)/trajpred reproduce --out out/reproduce

test: venv
	MUJOCO_GL=$${MUJOCO_GL:-osmesa} $(BIN)/pytest -q tests

lint: venv
	$(BIN)/ruff check .

quick: venv
	$(BIN)/trajpred reproduce --quick --out out/quick
