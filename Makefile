# The two commands: `make demo` (the main job on the embedded default) and `make test`.
# Both create or reuse .venv and install what they need from this project's own files.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.limbwatch-installed
DEMO_DIR ?= demo-out

.PHONY: demo test bench bench-small install clean

$(STAMP): pyproject.toml Makefile
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# torch first, pinned: this CPU build lies on the machine's disk (a bare `torch` would pull CUDA).
	$(BIN)/python -m pip install --quiet "torch==2.13.0"
	$(BIN)/python -m pip install --quiet -e ".[torch,sim,ray,serial,onnx,bench,dev]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/limbwatch inspect src/limbwatch/data/sample_trial.txt

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python benchmarks/run.py

bench-small: $(STAMP)
	$(BIN)/python benchmarks/run.py --small

clean:
	rm -rf $(DEMO_DIR) .pytest_cache build *.egg-info src/*.egg-info
