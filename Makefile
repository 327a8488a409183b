# Two commands do all the set-up: `make demo` and `make test`. Both create .venv and install
# graspd (and the Debian libraries its dependencies load) on first use; afterwards they are quick.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.graspd-installed
# Debian packages the Python wheels load: open3d links libusb (RealSense support); pybullet's
# EGL renderer plugin opens libEGL and libGL and renders with Mesa's software driver (without
# them the simulator falls back to its slower tiny renderer).
DEB_PACKAGES := libusb-1.0-0 libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri
# Which tests: `make test-all` also runs the trials marked slow.
PYTEST_SELECT ?= not slow
PYTEST_ARGS ?=
# The lock-step tests run on two pytest-xdist workers (the two cores the suite is measured
# on); then the tests that start daemons or the real-time simulator run on their own, one
# after another, as they would on a quiet machine (tests/conftest.py).
PYTEST_WORKERS ?= -n 2

.PHONY: demo test test-all lint bench setup sysdeps clean

demo: setup
	$(VENV)/bin/graspd demo

test: setup
	$(PY) -m pytest $(PYTEST_WORKERS) -m "($(PYTEST_SELECT)) and not live" $(PYTEST_ARGS)
	$(PY) -m pytest -m "($(PYTEST_SELECT)) and live" $(PYTEST_ARGS)

test-all: PYTEST_SELECT := slow or not slow
test-all: test

lint: setup
	$(VENV)/bin/ruff check .

bench: setup
	@$(PY) -c 'import ompl' 2>/dev/null \
	  || $(PY) -m pip install --quiet --disable-pip-version-check -e '.[bench]'
	$(VENV)/bin/graspd bench model

setup: sysdeps $(STAMP)

# Installs what is missing when running as root; otherwise names the command to run.
sysdeps:
	@missing=""; \
	for p in $(DEB_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "graspd: installing Debian packages:$$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null \
	      || { echo "graspd: apt-get install$$missing failed" >&2; exit 1; }; \
	  else \
	    echo "graspd: missing Debian packages:$$missing" >&2; \
	    echo "graspd: run 'sudo apt-get install$$missing' (or run make as root), then try again" >&2; \
	    exit 1; \
	  fi; \
	fi

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
	  || { echo "graspd: needs Python >= 3.11 (set PYTHON=...)" >&2; exit 1; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $@

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache .hypothesis
