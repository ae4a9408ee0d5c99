# nerfdyn — the two commands that matter: `make demo` (main job) and `make test` (test suite).
SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
ROOT := $(abspath $(dir $(lastword $(MAKEFILE_LIST))))
VENV := $(ROOT)/.venv
PY_FOR_VENV ?= $(shell command -v python3.11 || command -v python3.12 || echo python3)
STAMP := $(VENV)/.requirements.stamp
BUILD_STAMP := $(ROOT)/ros2_ws/install/.nerfdyn.stamp
# Rebuild when a package appears or changes its metadata, or when a file is added to or removed from a
# launch/ or config/ directory (setup.py globs them at build time; --symlink-install links existing ones).
PKG_FILES := $(shell find $(ROOT)/src -name setup.py -o -name setup.cfg -o -name package.xml) \
             $(wildcard $(ROOT)/src/*/launch $(ROOT)/src/*/config)
ENV := source $(ROOT)/env.sh
PYTEST_ARGS ?=

.PHONY: setup venv build test test-slow lint demo record-demo datagen clean help

help:
	@echo "make setup      create .venv (pinned deps) and colcon-build ros2_ws (idempotent)"
	@echo "make demo       main job: sim, mask, model and planner nodes sort two boxes; reports/demo/<time>/"
	@echo "                (ARGS='--timeout 600 --image-size 64 ...'; ARGS=--help lists the options)"
	@echo "make record-demo  the old demo: sim_node + record a short bag, print per-topic counts"
	@echo "make test       the whole default test suite (unit + integration, real processes)"
	@echo "make test-slow  the slow tests too (marked @pytest.mark.slow)"
	@echo "make lint       ruff check"
	@echo "make datagen    generate a 4-object training set (ARGS='--episodes 100 ...')"

setup: venv build

venv: $(STAMP)

$(STAMP): $(ROOT)/requirements.txt
	@if [ ! -x $(VENV)/bin/python ]; then \
	  echo "[setup] creating $(VENV) with $(PY_FOR_VENV)"; $(PY_FOR_VENV) -m venv $(VENV); fi
	@$(VENV)/bin/python -c 'import sys; assert sys.version_info[:2] in ((3, 11), (3, 12)), sys.version' \
	  || { echo "[setup] need Python 3.11 or 3.12 for the ROS 2 wheels"; exit 1; }
	$(VENV)/bin/python -m pip install --quiet --disable-pip-version-check -r $(ROOT)/requirements.txt
	@touch $(STAMP)

build: $(BUILD_STAMP)

$(BUILD_STAMP): $(STAMP) $(PKG_FILES)
	@# a source file deleted since the last build leaves a dangling symlink that stops colcon's copy step
	@[ ! -d $(ROOT)/ros2_ws/build ] || find $(ROOT)/ros2_ws/build -xtype l -delete
	$(ENV) --no-workspace && cd $(ROOT)/ros2_ws && \
	  colcon build --symlink-install --event-handlers console_cohesion- summary+
	@touch $(BUILD_STAMP)

test: setup
	$(ENV) && cd $(ROOT) && python -m pytest -m "not slow" $(PYTEST_ARGS)

test-slow: setup
	$(ENV) && cd $(ROOT) && python -m pytest $(PYTEST_ARGS)

lint: venv
	$(VENV)/bin/ruff check $(ROOT)

demo: setup
	$(ENV) && cd $(ROOT) && ros2 run nerfdyn_bringup demo $(ARGS)

record-demo: setup
	$(ENV) && cd $(ROOT) && python tools/demo_record.py $(ARGS)

datagen: setup
	$(ENV) && cd $(ROOT) && ros2 run nerfdyn_sim datagen $(ARGS)

clean:
	rm -rf $(ROOT)/ros2_ws/build $(ROOT)/ros2_ws/install $(ROOT)/ros2_ws/log
