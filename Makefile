# skinlearn — every target does its own set-up on a fresh machine.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
PYTEST_ARGS ?= -m 'not slow and not cluster'

.PHONY: install test test-cluster lint demo realdata bench acceptance clean js-deps firmware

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
	  $(if $(and $(filter rod,$(PLANT)),$(wildcard data/demo/report.json)),--beside data/demo/report.json,) \
	  $(if $(REALDATA),--realdata $(RD_OUT)/models/jd-chrono --realdata $(RD_OUT)/models/jd-cross,)
ifneq ($(REALDATA),)
demo: realdata
endif

# The real juneduke arm-model recordings (docs/training.md "Real data"): import both splits,
# train and score the configuration that wins there (about 20 min on 2 busy cores).
RD_DIR ?= ../shared/realdata/juneduke-armmodel
RD_OUT := data/realdata
RD_IMPORT := --input 'bicep_volume:mL=BicepVolume*' --input 'tricep_volume:mL=TricepVolume*' \
  --sensor 'bicep_optical:V=BicepOptical*' --sensor 'tricep_optical:V=TricepOptical*' \
  --target 'curvature_rad:deg=Angle*' --map 't_s=Time*' --resample --rate 50 --max-gap-s 0.2 \
  --overwrite
RD_TRAIN := --hidden 10,20,30 --ensemble 5 --linear-path --weight-decay 1e-2 \
  --stop-on alpha+beta --jobs 1
realdata: install
	$(BIN)/skinlearn dataset import $(RD_DIR)/DataSet1.mat $(RD_DIR)/DataSet2.mat $(RD_IMPORT) \
	  --split 70/7.5/7.5/15 --out $(RD_OUT)/jd-chrono
	$(BIN)/skinlearn dataset import $(RD_DIR)/DataSet1.mat $(RD_DIR)/DataSet2.mat $(RD_IMPORT) \
	  --split 70/15/15 --test DataSet2 --out $(RD_OUT)/jd-cross
	for s in chrono cross; do \
	  $(BIN)/skinlearn train $(RD_OUT)/jd-$$s $(RD_TRAIN) --out $(RD_OUT)/models/jd-$$s && \
	  $(BIN)/skinlearn evaluate $(RD_OUT)/models/jd-$$s $(RD_OUT)/jd-$$s || exit 1; \
	done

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
