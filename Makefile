# skinlearn — every target does its own set-up on a fresh machine.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
PYTEST_ARGS ?= -m 'not slow and not cluster'

.PHONY: install test test-cluster lint demo bench acceptance clean js-deps firmware

install: $(STAMP)

# torch first, pinned, so pip takes the local CPU wheel instead of a CUDA build.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev,live,rod]'
	touch $(STAMP)

lint: install
	$(BIN)/ruff check skinlearn tests bench
	$(BIN)/ruff format --check skinlearn tests bench
	$(BIN)/mypy

# Independent MCAP readers (npm @mcap/core) that the tests open our files with, and the
# Foxglove WebSocket client (npm @foxglove/ws-protocol) that watches a --live session.
JS_STAMP := tests/js/node_modules/.installed
js-deps: $(JS_STAMP)
$(JS_STAMP): tests/js/package.json tests/js/package-lock.json
	@if command -v npm >/dev/null 2>&1; then \
	  npm ci --prefix tests/js --no-audit --no-fund --silent && touch $(JS_STAMP); \
	else echo "npm not found: the @mcap/core reader test will be skipped"; fi

test: lint js-deps
	$(BIN)/pytest -n 2 $(PYTEST_ARGS)

# The Ray backend (the skinlearn[cluster] extra): a local Ray per test, one test at a time.
CLUSTER_STAMP := $(VENV)/.installed-cluster
$(CLUSTER_STAMP): $(STAMP)
	$(BIN)/pip install --quiet -e '.[dev,cluster]'
	touch $(CLUSTER_STAMP)

test-cluster: $(CLUSTER_STAMP)
	$(BIN)/pytest -n 0 -m 'cluster and not slow'

# PLANT=rod: the same chain on the MuJoCo rod plant into data/demo-rod, beside data/demo's run
# when there is one.
PLANT ?= pcc
DEMO_OUT := data/demo$(if $(filter rod,$(PLANT)),-rod,)
demo: install
	$(BIN)/skinlearn demo --out $(DEMO_OUT) --plant $(PLANT) $(if $(QUICK),--quick,) \
	  $(if $(SEGMENTS),--segments $(SEGMENTS),) \
	  $(if $(and $(filter rod,$(PLANT)),$(wildcard data/demo/report.json)),--beside data/demo/report.json,)

# Paper-scale acceptance checks (minutes): training figures of issue 6 and the like.
acceptance: install js-deps $(CLUSTER_STAMP)
	$(BIN)/pytest -m slow -s

# Every benchmark prints its figure beside a baseline measured in the same run.
bench: install $(CLUSTER_STAMP)
	$(BIN)/python bench/twin_speed.py
	$(BIN)/python bench/dataset_build.py
	$(BIN)/python bench/train_speed.py
	$(BIN)/python bench/sweep_backend.py
	$(BIN)/python bench/control_tick.py
	$(BIN)/python bench/record_realtime.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache

# Arduino firmware (needs gcc-avr, avr-libc, arduino-core-avr, arduino-mk): the skin board
# (Uno), the valve board (Mega 2560) and the valve board built to do both (COMBINED=1).
firmware:
	$(MAKE) -C firmware/skin_board
	$(MAKE) -C firmware/valve_board
	$(MAKE) -C firmware/valve_board COMBINED=1

# docs/cli.md from the Typer app, and the Foxglove layout (tests fail when they are out of date).
.PHONY: docs
docs: install
	COLUMNS=100 TERM=dumb NO_COLOR=1 $(BIN)/typer --app app skinlearn.cli utils docs --name skinlearn --output docs/cli.md
	$(BIN)/python -m skinlearn.cli.layout > docs/foxglove/skinlearn-layout.json
