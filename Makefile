# flm_ros: the two commands of the README, and their helpers.
#
#   make run     the main job: the four paper cases through the real ROS graph -> runs/latest
#   make test    ruff, then the whole test suite (what .ci/run runs)
#   make bench   the benchmarks (bench/run.py)
#   make lint    ruff only
#   make venv    only create/update .venv
#   make clean   remove .venv and build debris
#
# The first target that needs it creates .venv with `python3 -m venv`, installs requirements*.txt and
# our packages under src/ (editable: edits to the Python sources apply at once; setup.py also installs
# lib/<pkg>/<exe> wrappers, the ament index marker, package.xml, launch and config files, which are
# copies). It reinstalls only when an install input changes: the stamp's name carries a hash of
# requirements*.txt and the packages' setup.py, setup.cfg, package.xml, resource marker and the
# launch/config files (names and contents). The install log is .venv/install.log.

SHELL := /bin/bash
.SHELLFLAGS := -euo pipefail -c
.ONESHELL:
.DEFAULT_GOAL := help
.DELETE_ON_ERROR:

PYTHON ?= python3
VENV ?= .venv
# Per-test limit (pytest-timeout): a hung DDS wait must fail its test, not the whole CI budget.
TEST_TIMEOUT ?= 600
# pytest-xdist workers: the process tests wait on discovery and on each other's processes more
# than they compute, so two workers on 2 cores took the suite from 17 min 27 s to 9 min 19 s
# (fresh clones, 2026-12-23); each test leases its own ROS_DOMAIN_ID, so workers never meet.
TEST_WORKERS ?= 2
PYTEST_ARGS ?=
RUN_ARGS ?= --out runs/latest
PIP_VERSION ?= 26.3

ROOT := $(CURDIR)
VENV_DIR := $(abspath $(VENV))
VPY := $(VENV_DIR)/bin/python
PACKAGES := src/flm_core src/flm_ros_common src/flm_description src/flm_plant src/flm_controller src/flm_tools \
	src/flm_bringup
INSTALL_INPUTS := $(sort requirements.txt requirements-dev.txt \
	$(wildcard $(addsuffix /setup.py,$(PACKAGES)) $(addsuffix /setup.cfg,$(PACKAGES)) \
	           $(addsuffix /package.xml,$(PACKAGES)) $(addsuffix /resource/*,$(PACKAGES)) \
	           src/flm_bringup/launch/*.launch.py src/flm_bringup/config/*.yaml \
	           src/flm_description/launch/*.launch.py src/flm_description/urdf/* src/flm_description/rviz/* src/flm_description/foxglove/*))
INSTALL_HASH := $(shell cd $(ROOT) && sha256sum $(INSTALL_INPUTS) | sha256sum | cut -c1-16)
STAMP := $(VENV_DIR)/.flm-installed-$(INSTALL_HASH)
# Serialises venv updates between concurrent `make` runs in this work tree.
LOCK := /tmp/flm-venv-$(shell printf %s '$(VENV_DIR)' | sha256sum | cut -c1-12).lock

# One environment for everything the venv runs: the ROS wheels keep their ament index in the venv;
# a sourced ROS install (PYTHONPATH, LD_LIBRARY_PATH of another Python) must not leak in, and the
# wheels' bootstrapper must set LD_LIBRARY_PATH for THIS venv (it skips when its guard is set).
export AMENT_PREFIX_PATH := $(VENV_DIR)
export RMW_IMPLEMENTATION := rmw_fastrtps_cpp
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
unexport PYTHONPATH LD_LIBRARY_PATH _ROS_WHEELS_BOOTSTRAP_COMPLETE ROS_LOCALHOST_ONLY PYTHONHOME

.PHONY: help venv test lint run bench clean

help:
	@sed -n 's/^#   //p' $(firstword $(MAKEFILE_LIST))

venv: $(STAMP)

$(STAMP):
	@exec 9>'$(LOCK)'
	flock 9
	if [ -e '$@' ]; then exit 0; fi  # another make finished the same install while we waited
	if [ ! -x '$(VPY)' ]; then
	  '$(PYTHON)' -c 'import sys; sys.exit(sys.version_info < (3, 11))' || {
	    echo "error: $(PYTHON) is $$('$(PYTHON)' -V 2>&1); flm_ros needs Python 3.11 or newer (make PYTHON=python3.X)" >&2
	    exit 1; }
	  if ! '$(PYTHON)' -c 'import ensurepip, venv' 2>/dev/null; then
	    pkg=python$$('$(PYTHON)' -c 'import sys; print("%d.%d" % sys.version_info[:2])')-venv
	    if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
	      echo "make: $(PYTHON) cannot create a venv (no ensurepip): installing $$pkg with apt-get"
	      apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$$pkg"
	    else
	      echo "error: $(PYTHON) cannot create a venv (no ensurepip); install it with: sudo apt-get install $$pkg" >&2
	      exit 1
	    fi
	  fi
	  echo "make: creating $(VENV_DIR) with $$('$(PYTHON)' -V)"
	  '$(PYTHON)' -m venv '$(VENV_DIR)' || { rm -rf '$(VENV_DIR)'; echo "error: $(PYTHON) -m venv failed" >&2; exit 1; }
	fi
	rm -f '$(VENV_DIR)'/.flm-installed-*
	log='$(VENV_DIR)/install.log'
	: >"$$log"
	step() {
	  echo "make: $$1"; shift
	  "$$@" >>"$$log" 2>&1 || { tail -n 40 "$$log" >&2; echo "error: '$$*' failed (whole log: $$log)" >&2; exit 1; }
	}
	step "pip $(PIP_VERSION)" '$(VPY)' -m pip install --upgrade pip==$(PIP_VERSION)
	step "installing requirements.txt and requirements-dev.txt (first time: a few minutes)" \
	  '$(VPY)' -m pip install -r requirements.txt -r requirements-dev.txt
	# Editable, PEP 660, no build isolation: builds against the venv's pinned setuptools, needs no
	# index once the venv exists, and the venv runs our Python sources in place.
	step "installing $(notdir $(PACKAGES)) (editable)" \
	  '$(VPY)' -m pip install --no-deps --no-build-isolation --use-pep517 $(addprefix -e ,$(PACKAGES))
	step "pip check" '$(VPY)' -m pip check
	touch '$@'

test: $(STAMP)
	@if ! command -v check_urdf >/dev/null && [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
	  echo "make: installing liburdfdom-tools with apt-get (check_urdf, for tests/tools/test_description.py)"
	  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq liburdfdom-tools; } \
	    >/dev/null 2>&1 || echo "make: warning: liburdfdom-tools could not be installed; its test skips" >&2
	fi
	echo '$$ ruff check .'
	'$(VENV_DIR)/bin/ruff' check .
	# Byte-compile our sources (only what changed): under PYTHONDONTWRITEBYTECODE, which this
	# machine's shells set, no process writes them, and every node and command process the suite
	# starts compiled the modules it imports anew (0.1-0.15 s of CPU for a node's, measured here).
	'$(VPY)' -m compileall -q src
	# Inside `make test` a missing rclpy or package install fails the tests that would skip.
	export FLM_TEST_REQUIRE_ROS=1
	# tests/core/test_recorded.py holds trajectories bit for bit as OpenBLAS's AVX2 (Haswell)
	# kernels compute them; on an AVX-512 machine OpenBLAS picks SkylakeX kernels, whose products
	# (scipy's expm, the observer's gain) differ in the last bit. Every test process and node
	# inherits the same choice, so within the suite offline and ROS runs still compare exactly.
	if grep -qw avx2 /proc/cpuinfo 2>/dev/null; then export OPENBLAS_CORETYPE=Haswell; fi
	# --durations: the slowest tests close every log, so the suite's time has names attached.
	# --dist loadgroup: the tests of a file that share a module fixture run on one worker
	# (tests/conftest.py groups them), every other test goes to whichever worker is free.
	echo '$$ pytest -n $(TEST_WORKERS) --dist loadgroup --timeout=$(TEST_TIMEOUT) --durations=30 tests $(PYTEST_ARGS)'
	status=0
	'$(VENV_DIR)/bin/pytest' -n $(TEST_WORKERS) --dist loadgroup --timeout=$(TEST_TIMEOUT) --durations=30 tests $(PYTEST_ARGS) || status=$$?
	if [ $$status -eq 5 ]; then echo "error: pytest collected no tests" >&2; fi
	exit $$status

lint: $(STAMP)
	@'$(VENV_DIR)/bin/ruff' check .

run: $(STAMP)
	@'$(VENV_DIR)/bin/flm' table --ros $(RUN_ARGS)

bench: $(STAMP)
	@'$(VPY)' bench/run.py

clean:
	rm -rf '$(VENV_DIR)' build install log $(addsuffix /build,$(PACKAGES)) $(addsuffix /*.egg-info,$(PACKAGES))
