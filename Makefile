# Set-up and the two README commands. Everything lives in .venv at the repo root.
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.teasim-installed

.PHONY: setup episode scene test bench clean

$(STAMP): pyproject.toml
	@# pyrealsense2 needs Debian's libusb-1.0-0 at import time.
	@if ! ldconfig -p | grep -q 'libusb-1.0.so.0'; then \
		(apt-get install -y libusb-1.0-0 || (apt-get update && apt-get install -y libusb-1.0-0)); fi
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	@# torch first and exactly pinned: an open range pulls several GB of CUDA wheels.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

episode: $(STAMP)
	$(VENV)/bin/teasim episode --out runs/episode --overwrite

scene: $(STAMP)
	$(VENV)/bin/teasim scene --out runs/scene --overwrite

# Two pytest-xdist workers, whole files to one worker (module fixtures render once): the suite is single-threaded
# work, and CI has two cores.
test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(PY) -m pytest -q -n 2 --dist loadfile

bench: $(STAMP)
	$(PY) bench/run_all.py

clean:
	rm -rf $(VENV) runs
