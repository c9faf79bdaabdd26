# shallowsim — `make demo` sets up .venv and runs a bundled case; `make test` runs the test suite;
# `make validate` runs every bundled case with both methods and writes validation/REPORT.md.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: setup demo test test-slow bench validate clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

demo: setup
	$(BIN)/shallowsim run dambreak_channel_sph --out runs/dambreak_channel_sph
	@echo "open runs/dambreak_channel_sph/dambreak_channel_sph.pvd (or .xdmf) in ParaView"

test: setup
	$(BIN)/python -m pytest -q -n auto

test-slow: setup
	$(BIN)/python -m pytest -q -n auto -m slow

bench: setup
	$(BIN)/python benchmarks/bench_sph.py
	$(BIN)/python benchmarks/bench_cases.py
	$(BIN)/python benchmarks/bench_nvm.py
	$(BIN)/python benchmarks/bench_memory.py

validate: setup
	$(BIN)/python benchmarks/validate.py --out validation

clean:
	rm -rf runs .pytest_cache
	find . -name __pycache__ -not -path './$(VENV)/*' -exec rm -rf {} +
