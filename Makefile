# Two entry points, each doing its own set-up on a fresh clone:
#   make demo   -> the best recipe vs the paper's quick protocol vs dqn on CartPole (configs/demo.yaml):
#                  one table, its first line says which arm won; run folders under results/
#   make test   -> the test suite (slow tests skipped; `make test-slow` runs them)
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first: the CPU build on local disk; a bare requirement would pull a CUDA build
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e ".[test]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/rrt-ray demo configs/demo.yaml

# two workers (pytest-xdist), one file each at a time: a file's module fixtures (one shared run, one Ray) stay whole
test: $(STAMP)
	$(BIN)/python -m pytest -m "not slow" -q -n 2 --dist loadfile --no-loadscope-reorder

test-slow: $(STAMP)
	$(BIN)/python -m pytest -m slow -q

bench: $(STAMP)
	$(BIN)/python benchmarks/tree_growth.py

# the generated field reference in docs/configuration.md (rrt-ray explain --markdown)
docs-config: $(STAMP)
	$(BIN)/python -m rrt_ray.report.explain docs/configuration.md

.PHONY: install demo test test-slow bench docs-config
