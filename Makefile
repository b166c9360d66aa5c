# RoboCloud: every target creates and uses the project's own virtual environment in .venv/.
#   make test     install everything (system packages too) and run lint, types, the aarch64
#                 wheel check of the robot install and tests
#   make test-arm64  the robot side on emulated arm64 (root; CI runs it after make test)
#   make demo     run the whole system against the emulated robot and write out/map.png
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-$(shell cat pyproject.toml | sha1sum | cut -c1-12)

.PHONY: all setup sysdeps test test-arm64 lint types arm-wheels pytest demo demo-serve lcm-gen lcm-jar lcm-spy bench clean

all: test

sysdeps:
	bash scripts/install_system_deps.sh

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@rm -f $(VENV)/.installed-*
	@touch $@

setup: sysdeps $(STAMP)

SRC := agent edge_server firmware_bridge lcmtypes tests bench scripts

lint: setup
	$(VENV)/bin/ruff check $(SRC)
	$(VENV)/bin/ruff format --check $(SRC)

types: setup
	$(VENV)/bin/mypy

pytest: setup
	$(PY) scripts/gen_lcmtypes.py --check
	$(VENV)/bin/pytest -q

# the robot's install ('.[agent]') must resolve from wheels on linux aarch64, CPython 3.11-3.13
# (downloads cached in ~/.cache/robocloud/arm-wheels, outside the repository)
arm-wheels: setup
	$(PY) scripts/check_arm_wheels.py

test: lint types arm-wheels pytest

# CI runs it after `make test` (.ci/run): the robot install ('.[agent]' from wheels) and a subset of
# the agent_only tests in a Debian bookworm arm64 root under qemu-user-static (root needed; the
# root is cached in /var/cache/robocloud), plus one recorded frame checked against x86_64's
# committed output (codec byte for byte, >= 99.9 % of object points)
test-arm64: setup
	bash scripts/test_arm64.sh

lcm-gen: setup
	$(PY) scripts/gen_lcmtypes.py

lcm-jar: setup
	$(PY) -m lcmtypes.spy build

lcm-spy: lcm-jar
	$(PY) -m lcmtypes.spy run

# make demo WORLD=path/to/room.toml MODEL=models/mine (both optional; docs/byo.md)
DEMO_ARGS = $(if $(WORLD),--world $(WORLD)) $(if $(MODEL),--model-dir $(MODEL))

demo: setup
	$(PY) -m edge_server.demo $(DEMO_ARGS)

demo-serve: setup
	$(PY) -m edge_server.demo --serve $(DEMO_ARGS)

bench: setup
	$(PY) bench/run_all.py

clean:
	rm -rf build out .pytest_cache .mypy_cache .ruff_cache
