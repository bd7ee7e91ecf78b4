# bevgrasp — one command to set up, one to run the demo, one to test.
# Every target first makes .venv (Python 3.11+, everything the project needs, pinned torch).

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: setup demo test lint bench sample-data clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@# open3d needs the system library libusb-1.0.
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing libusb-1.0-0 (needed by open3d)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null; \
	  else \
	    echo "warning: libusb-1.0 is missing; install it (apt-get install libusb-1.0-0) for open3d" >&2; \
	  fi; \
	fi
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	@# torch is pinned: 2.13.0 is the CPU build; other versions pull gigabytes of CUDA.
	$(PY) -m pip install -q 'torch==2.13.0'
	$(PY) -m pip install -q -e '.[dev]'
	@touch $@

demo: setup
	@mkdir -p out/demo
	$(BIN)/bevgrasp pose sample_data --diag out/demo/diag --out out/demo/grasps.jsonl
	@echo
	@echo "grasps:   out/demo/grasps.jsonl ($$(wc -l < out/demo/grasps.jsonl) records)"
	@echo "pictures: out/demo/diag/ (NAME.png: boxes and grasps; NAME_objK_bev.png: BEV grids)"

test: setup
	$(PY) -m pytest -q

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

bench: setup
	$(PY) benchmarks/bench_pipeline.py

sample-data: setup
	$(PY) scripts/make_sample_data.py sample_data

clean:
	rm -rf out .pytest_cache .mypy_cache .ruff_cache
