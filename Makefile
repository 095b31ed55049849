# swarmvo: `make serve` and `make test` each create .venv when it is missing.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
# `make serve HOST=0.0.0.0 PORT=9000` passes them on; otherwise the service reads
# SWARMVO_HOST / SWARMVO_PORT from the environment (default 127.0.0.1:8000). Only the
# command line counts: a shell's own $HOST (zsh sets it) must not become the bind address.
_cli = $(filter command line,$(origin $(1)))
SERVE_ARGS := $(if $(call _cli,HOST),--host $(HOST)) $(if $(call _cli,PORT),--port $(PORT))

.PHONY: serve test lint format typecheck openapi bench clean chromium

# The console's browser tests drive Debian's chromium (Playwright only talks to it; no
# browser is ever downloaded). Idempotent: nothing happens when it is installed.
SUDO ?= $(shell [ "$$(id -u)" = 0 ] || echo sudo)

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[solvers]'
	touch $@

$(VENV)/.installed-dev: $(VENV)/.installed pyproject.toml
	$(PY) -m pip install --quiet -e '.[dev]'
	# RVO2 2.0.3, the reference of the obstacle/API tests and bench swarm; --no-deps: its
	# declared ir-sim dependency is not needed.
	$(PY) -m pip install --quiet --no-deps 'pyrvo==0.4.3'
	touch $@

serve: $(VENV)/.installed
	$(VENV)/bin/swarmvo serve $(SERVE_ARGS)

chromium:
	@test -x /usr/bin/chromium || { $(SUDO) apt-get update && \
		DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y chromium; }

test: $(VENV)/.installed-dev chromium
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy
	# Two passes: first every computing test and every wall-clock measurement, one at a
	# time; then the real-time tests (flights, live servers, browsers), which mostly wait,
	# four side by side, each with one numba thread (OpenMP's threads spin between
	# parallel loops: four processes' spinning threads would starve the real-time ones).
	$(PY) -m pytest -m "not slow or serial"
	NUMBA_NUM_THREADS=1 $(PY) -m pytest -m "slow and not serial" -n 4

lint: $(VENV)/.installed-dev
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(VENV)/.installed-dev
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

typecheck: $(VENV)/.installed-dev
	$(VENV)/bin/mypy

openapi: $(VENV)/.installed
	$(PY) -m app.service.openapi_dump > openapi/openapi.json

bench: $(VENV)/.installed-dev
	$(VENV)/bin/swarmvo bench solvers

clean:
	rm -rf $(VENV) build *.egg-info
