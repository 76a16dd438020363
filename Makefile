# Two entry points for a fresh clone: `make demo` (the main job) and `make test` (the whole suite).
# Both run scripts/setup.sh first, which creates .venv and installs what the project needs; `make
# test` also runs scripts/setup-cycles.sh (.venv-cycles: bpy 4.5 for the Cycles backend, which pins
# numpy < 2) and then the Cycles tests there, so lterror is tested on both numpy lines.
# `make check` is the fast lane while working: the suite without the tests marked slow (about a
# minute); CI and a change's last run use `make test`.
VENV ?= .venv
BIN := $(VENV)/bin
CYCLES_VENV ?= .venv-cycles
# the Cycles backend, and the golden cases, precision, kernel, fused-pass and NPZ-writer tests again (lterror on numpy 1.26)
CYCLES_TESTS := tests/render/test_cycles.py tests/test_golden.py tests/test_precision.py tests/test_kernel.py tests/test_native.py tests/io/test_arrays.py

.PHONY: setup setup-cycles demo test test-cycles check bench clean

setup:
	@bash scripts/setup.sh "$(VENV)"

setup-cycles:
	@bash scripts/setup-cycles.sh "$(CYCLES_VENV)"

demo: setup
	$(BIN)/lterror demo

test: setup setup-cycles
	$(BIN)/python -m pytest -q
	$(CYCLES_VENV)/bin/python -m pytest -q $(CYCLES_TESTS)

test-cycles: setup-cycles
	$(CYCLES_VENV)/bin/python -m pytest -q $(CYCLES_TESTS)

check: setup
	$(BIN)/python -m pytest -q -m "not slow"

bench: setup
	$(BIN)/python benchmarks/analyze.py

clean:
	rm -rf "$(VENV)" "$(CYCLES_VENV)" build src/*.egg-info .pytest_cache
