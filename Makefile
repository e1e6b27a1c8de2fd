# servo_ros: the two commands a newcomer needs are `make run` and `make test`.
SHELL := /bin/bash
VENV  ?= .venv
PYBIN := $(VENV)/bin/python
STAMP := $(VENV)/.servo_ros-setup
ARGS  ?=

# the first CPython 3.11-3.13 on PATH (the ROS 2 Jazzy wheels exist for those)
PYTHON ?= $(shell for p in python3 python3.12 python3.13 python3.11; do \
	command -v $$p >/dev/null 2>&1 && $$p -c 'import sys; sys.exit(not (3,11) <= sys.version_info[:2] <= (3,13))' 2>/dev/null \
	&& { echo $$p; break; }; done)

.PHONY: setup run reproduce test lint typecheck unit bench bench-quick faults soak clean

setup: $(STAMP)

$(STAMP): setup.py setup.cfg package.xml
	@test -n "$(PYTHON)" || { echo 'need CPython 3.11, 3.12 or 3.13 on PATH' >&2; exit 1; }
	@test -x $(PYBIN) || $(PYTHON) -m venv $(VENV)
	$(PYBIN) -m pip install -q --disable-pip-version-check -e '.[ros,report,test]'
	@touch $@

# the main job: the live loop as ROS 2 nodes, recorded, checked and reported
RUN_DIR ?= out/run-$(shell date +%Y%m%d-%H%M%S)
run: setup
	$(VENV)/bin/servo-ros run --scenario large_step --bag $(RUN_DIR)/bag $(ARGS)
	$(VENV)/bin/servo-ros check $(RUN_DIR)/bag
	$(VENV)/bin/servo-ros report $(RUN_DIR)/bag -o $(RUN_DIR)/report
	@echo "bag:    $(RUN_DIR)/bag"
	@echo "report: $(RUN_DIR)/report/index.html"

reproduce: setup
	$(VENV)/bin/servo-ros design
	$(VENV)/bin/servo-ros reproduce

lint: setup
	$(VENV)/bin/ruff check servo_ros tools tests launch examples
	$(VENV)/bin/ruff format --check servo_ros tools tests launch examples

typecheck: setup
	$(VENV)/bin/mypy

# the unit tests and the fast subset of the fault suite (marker fast_faults, tests/faults/conftest.py)
unit: setup
	$(PYBIN) -m pytest -q $(ARGS)

test: lint typecheck unit

bench: setup
	$(PYBIN) -m tools.bench $(ARGS)

bench-quick: setup
	$(PYBIN) -m tools.bench --quick $(ARGS)

# the whole fault-injection suite (issue 6); figures of every fault to out/faults.jsonl
faults: setup
	@mkdir -p out && rm -f out/faults.jsonl
	SERVO_ROS_FAULTS_REPORT=$(CURDIR)/out/faults.jsonl $(PYBIN) -m pytest -q -rxs tests/faults -m faults $(ARGS)

# MINUTES of the loop in real time with recorder, monitor and reference (not CI); the RSS
# slope of every node is judged from 15 minutes on: make soak MINUTES=30
MINUTES ?= 10
soak: setup
	$(PYBIN) -m tools.faults.soak --minutes $(MINUTES) --out out/soak-$(shell date +%Y%m%d-%H%M%S) $(ARGS)

clean:
	rm -rf $(VENV) build install log .mypy_cache .ruff_cache .pytest_cache
