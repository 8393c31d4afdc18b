# Two entry points for a fresh machine (Debian/Ubuntu, Python >= 3.10):
#   make run    install everything, then run the main job on the embedded default
#   make test   install everything, then run the whole test suite
VENV   ?= .venv
PYTHON ?= python3
PY     := $(VENV)/bin/python
SUDO   := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: run test test-long install system-deps clean

# The main job: serve plans on synthetic frames with the embedded I3RS and publishes over loopback zenoh;
# echo, a reference controller-side subscriber, prints the paths.
run: install
	$(VENV)/bin/s2p2-edge echo --listen tcp/127.0.0.1:7447 --seconds 25 & \
	sleep 2; $(VENV)/bin/s2p2-edge serve --camera synthetic --frames 300 --realtime --goal 4,0,0 \
	    --connect tcp/127.0.0.1:7447; status=$$?; wait; exit $$status

# The lint (ruff: pyflakes, pycodestyle, bugbear, no unexplained blind except, no print in the library), the
# format check (`ruff format`: run it before committing) and the type check (mypy on s2p2_edge and
# s2p2_edge_train, configured in pyproject.toml) first: seconds, and a red one is a red run.
# The suite runs on TEST_WORKERS processes (pytest-xdist; 2 by default, the CI machine's cores; 0 runs it in
# this process, as a bare `pytest` does).
TEST_WORKERS ?= 2
test: install
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(PY) -m mypy
	$(PY) -m pytest -n $(TEST_WORKERS)

# Runs of minutes (a 20,000-frame serve run with flat memory), kept out of `make test`.
test-long: install
	$(PY) -m pytest -m long

install: system-deps $(VENV)/.installed

# pyrealsense2 needs the USB library at import time, also for recordings; shellcheck checks deploy/'s scripts.
SYSTEM_PACKAGES := libusb-1.0-0 shellcheck openssl
system-deps:
	@dpkg -s $(SYSTEM_PACKAGES) >/dev/null 2>&1 || { $(SUDO) apt-get update -qq && \
	    $(SUDO) apt-get install -y -qq $(SYSTEM_PACKAGES); }

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q -e ".[dev,train,plot]"
	touch $@

clean:
	rm -rf $(VENV) preview.png .mypy_cache
