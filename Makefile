# Every target creates or updates the virtual environment first, so each works on a fresh machine.
PYTHON ?= python3
VENV   := .venv
BIN    := $(CURDIR)/$(VENV)/bin
STAMP  := $(VENV)/.installed-$(shell cat requirements.txt | cksum | cut -d' ' -f1)
export PATH := $(BIN):$(PATH)
export MUJOCO_GL ?= egl

.PHONY: venv repro smoke test test-fast lint docs bench bench-pipeline calibrate firmware-test mlflow-ui

$(STAMP): requirements.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -r requirements.txt
	rm -f $(VENV)/.installed-* && touch $@

venv: $(STAMP)

repro: venv          ## the whole pipeline on the simulated rig, default profile
	dvc repro

smoke: venv          ## the same pipeline on the tiny smoke profile, in a scratch workspace (.smoke/)
	python -m src.smoke --dir .smoke

test: venv           ## the test suite (tiny profile, same code paths)
	python -m pytest -q

test-fast: venv      ## the suite without the end-to-end smoke pipeline (a few minutes)
	python -m pytest -q -m "not slow"

lint: venv
	ruff check src scripts tests

docs: venv           ## rewrite the README's headline table from reports/, check every figure the docs quote
	python -m src.docs --write --check

bench: venv          ## benchmarks; each writes reports/bench/<topic>.json
	python -m src.bench

bench-pipeline: venv ## a bare rebuild in a scratch workspace, timed per stage: reports/bench/pipeline.json
	python -m src.bench pipeline

calibrate: venv      ## the sim's calibration figures against the paper's robot
	python -m src.rig.sim calibrate

mlflow-ui: venv      ## browse runs: prints each experiment's runs page, then serves 127.0.0.1:5000 (no job workers)
	python -m src.tracking_ui urls --store $(CURDIR)/mlflow.db --port 5000
	MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false mlflow ui --backend-store-uri sqlite:///$(CURDIR)/mlflow.db --host 127.0.0.1 --port 5000

firmware-test:       ## host-compiled firmware protocol tests (also run by `make test` through pytest)
	$(MAKE) -C firmware test
