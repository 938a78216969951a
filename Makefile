# obik: `make demo` runs the pipeline end to end, `make test` runs the checks and the test suite.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl

.PHONY: setup demo test lint bench compose-test clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml scripts/system-deps
	scripts/system-deps
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev,cotracker]'
	touch $@

demo: setup
	$(BIN)/obik demo

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy shared services

test: lint
	$(BIN)/pytest -m "not gpu and not compose"

compose-test: setup
	docker/make-base-image obik-base:bookworm
	docker/download-wheels $(BIN)/python
	OBIK_BASE_IMAGE=obik-base:bookworm docker-compose -f compose.yaml -f compose.test.yaml build -q
	OBIK_COMPOSE_REQUIRED=1 $(BIN)/pytest -m compose

bench: setup
	$(BIN)/python -m bench.summary

clean:
	rm -rf $(VENV) .obik .pytest_cache .mypy_cache .ruff_cache
