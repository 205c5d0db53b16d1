# Quick start: `make demo` runs the whole pipeline on the embedded default, `make test` runs the tests.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test install sysdeps bench clean

$(STAMP): setup.py
	@$(MAKE) --no-print-directory sysdeps
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	@# This machine keeps a CPU build of torch on disk; a plain `pip install torch` pulls a multi-GB CUDA build.
	@# GPU users: install your CUDA torch into .venv first, it is kept.
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

# open3d needs libusb-1.0 from the system.
sysdeps:
	@if ! ldconfig -p | grep -q libusb-1.0; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    (apt-get update -qq && apt-get install -y -qq libusb-1.0-0) >/dev/null; \
	  else echo "open3d needs libusb-1.0: run 'sudo apt-get install -y libusb-1.0-0'"; exit 1; fi; \
	fi

demo: $(STAMP)
	$(VENV)/bin/advo demo --out advo-demo

test: $(STAMP)
	$(PY) -m pytest -q tests

bench: $(STAMP)
	$(PY) tools/bench_eval.py

clean:
	rm -rf $(VENV) advo-demo *.egg-info
