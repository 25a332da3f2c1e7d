# heritage3d — the two commands of the README:
#   make demo   install what is missing, then run the main job on the bundled sample
#   make test   install what is missing, then run the tests
# Both are idempotent and take seconds once installed.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DEMO   ?= demo

.PHONY: install demo test test-all bench clean

install: $(STAMP)

# open3d needs libusb-1.0 at import time; it is absent on a fresh machine.
$(STAMP): pyproject.toml
	@ldconfig -p | grep -q 'libusb-1.0.so.0' || { \
	  echo "installing libusb-1.0-0 (needed by open3d)"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null; }
	@# headless chromium + its webdriver: the viewer's browser tests (tests/viewer)
	@test -x /usr/bin/chromium -a -x /usr/bin/chromedriver || { \
	  echo "installing chromium, chromium-driver (viewer tests)"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null; }
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	# torch/torchvision pinned to the builds on this machine's disk (others download GBs)
	$(BIN)/pip install -q "torch==2.14.1" "torchvision==0.29.1" -e ".[dev]"
	@# the pose prior's networks, out of the mediapipe 0.10.21 wheel (docs/prior.md)
	$(BIN)/heritage3d install-models
	@touch $@

demo: install
	$(BIN)/heritage3d demo $(DEMO)

test: install
	$(BIN)/python -m pytest -q

test-all: install
	$(BIN)/python -m pytest -q -m ""

clean:
	rm -rf $(DEMO) .pytest_cache
