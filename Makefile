# The two entry points of the README: `make demo` and `make test`.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow bench clean

# Open3D's wheel links libusb-1.0, which a bare Debian image lacks; fetch it from Debian's registry.
.PHONY: system-deps
system-deps:
	@ldconfig -p | grep -q 'libusb-1.0.so.0' || { \
	  echo 'installing libusb-1.0-0 (needed by open3d)'; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null; }

# Headless Chromium renders report.html and replay.html in tests/scan/test_html_in_chromium.py;
# Debian's `chromium`, from Debian's registry like libusb above. Without it those tests skip
# (saying why), so a failed install does not stop `make test`.
.PHONY: chromium
chromium:
	@command -v chromium >/dev/null || { \
	  echo 'installing chromium (headless page tests)'; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  { $$SUDO apt-get update -qq && $$SUDO env DEBIAN_FRONTEND=noninteractive \
	      apt-get install -y -qq chromium >/dev/null; } \
	  || echo 'chromium could not be installed: the headless page tests will be skipped'; }

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# torch is pinned to the CPU wheel first: a looser spec resolved later would pull a multi-GB CUDA build.
$(STAMP): $(BIN)/python pyproject.toml | system-deps
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# The main job, end to end in simulation (`drake-us scan --volunteer`): volunteer V1 (elbow
# 140 deg) seen by the camera, the atlas registered onto the bent arm, the 5 N scan along the
# radial artery with the OF-UNet keeping it centred, the vessel reconstructed against the truth;
# the run folder out/demo (report.html, replay.html) is what to open.
demo: $(STAMP)
	$(BIN)/drake-us scan --volunteer V1 --elbow-deg 140 --out out/demo

test: $(STAMP) chromium
	$(BIN)/python -m pytest -q

test-slow: $(STAMP) chromium
	$(BIN)/python -m pytest -q -m slow

clean:
	rm -rf $(VENV) *.egg-info
