# Two commands do everything on a fresh clone (both idempotent):
#   make demo   - set up, build, and run the closed-loop demo on the built-in simulator
#   make test   - set up, build, lint, and run the whole test suite
# Everything else here is what those two call.

SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
STAMP := $(VENV)/.installed
BUILD_STAMP := install/.built
ROS_ENV := source env.sh
PYTEST_ARGS ?=

.PHONY: setup build demo test lint reproduce clean

setup: $(STAMP)

$(STAMP): requirements.txt
	test -d $(VENV) || $(PYTHON) -m venv $(VENV)
	touch $(VENV)/COLCON_IGNORE
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -r requirements.txt
	touch $@

build: $(BUILD_STAMP)

$(BUILD_STAMP): $(STAMP) setup.py setup.cfg package.xml $(wildcard launch/* config/* models/*)
	source $(VENV)/bin/activate && export AMENT_PREFIX_PATH=$$VIRTUAL_ENV && \
		colcon --log-base log build --symlink-install --base-paths . --event-handlers console_direct- >/dev/null
	touch $@

lint: $(STAMP)
	$(VENV)/bin/ruff check .

demo: $(BUILD_STAMP)
	$(ROS_ENV) && iltd3 demo $(DEMO_ARGS)

test: $(BUILD_STAMP) lint
	$(ROS_ENV) && python -m pytest $(PYTEST_ARGS)

reproduce: $(BUILD_STAMP)
	$(ROS_ENV) && iltd3 reproduce $(REPRODUCE_ARGS)

clean:
	rm -rf build install log
