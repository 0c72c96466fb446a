# Ring-Rotor flight stack. Quickstart: `make demo`, `make test`.
# Every target installs what it needs first; re-runs reinstall nothing unchanged.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
PYTHON ?= python3
# Debian packages: the AVR toolchain, Arduino core and simavr for the servo firmware.
APT_PKGS := gcc-avr avr-libc binutils-avr arduino-core-avr simavr libsimavr-dev libsimavrparts1 avrdude gcc make openssl
# uv installs the exact versions of uv.lock (what CI tested); it is bootstrapped from PyPI at a pinned version.
UV_VERSION := 0.13.15
UV_HOME := .cache/uv-$(UV_VERSION)
UV := $(UV_HOME)/bin/uv
STAMP := $(VENV)/.stamp-$(shell cat pyproject.toml uv.lock 2>/dev/null | sha1sum | cut -c1-12)
APT_STAMP := .cache/apt-$(shell echo $(APT_PKGS) | sha1sum | cut -c1-12)
PYTEST_ARGS ?=

.PHONY: setup apt venv lock test demo firmware bench clean

setup: apt venv

apt: $(APT_STAMP)
$(APT_STAMP):
	@missing=""; for p in $(APT_PKGS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "[setup] installing Debian packages:$$missing"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends $$missing; \
	fi
	@mkdir -p .cache && touch $@

venv: $(STAMP)
$(UV):
	@echo "[setup] bootstrapping uv $(UV_VERSION) into $(UV_HOME)"
	@$(PYTHON) -m venv $(UV_HOME) && $(UV_HOME)/bin/python -m pip install -q "uv==$(UV_VERSION)"
$(STAMP): pyproject.toml uv.lock | $(UV)
	@echo "[setup] installing the project and the locked dependencies (uv.lock, extra 'test') into $(VENV)"
	@UV_PROJECT_ENVIRONMENT=$(VENV) $(UV) sync --locked --extra test --compile-bytecode --python $(PYTHON) -q
	@rm -f $(VENV)/.stamp-* && touch $@

# Re-resolve uv.lock after a change of pyproject.toml's dependencies (universal: every platform, aarch64 too).
lock: $(UV)
	$(UV) lock --python $(PYTHON)

firmware: apt
	$(MAKE) -C firmware_servo

# RINGROTOR_REQUIRE_SIMAVR=1: tests that need the real firmware under simavr fail (not skip) without it.
# RINGROTOR_REQUIRE_REALTIME=1: a HIL rig refused SCHED_RR (sim/hil.py RigConfig.realtime) is an error.
test: setup
	@if [ -f firmware_servo/Makefile ]; then $(MAKE) -s -C firmware_servo all host; fi
	RINGROTOR_REQUIRE_SIMAVR=1 RINGROTOR_REQUIRE_REALTIME=1 $(PY) -m pytest $(PYTEST_ARGS)

demo: setup
	@if [ -f firmware_servo/Makefile ]; then $(MAKE) -s -C firmware_servo all host; fi
	$(VENV)/bin/ringrotor-sim demo

clean:
	rm -rf build results .cache .pytest_cache
	@if [ -f firmware_servo/Makefile ]; then $(MAKE) -C firmware_servo clean; fi
