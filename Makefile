# Two entry points for a fresh clone: `make demo` (the main job) and `make test` (the whole suite).
# Both run scripts/setup.sh first, which creates .venv and installs what the project needs.
# `make check` is the fast lane while working: the suite without the tests marked slow (about a
# minute); CI and a change's last run use `make test`.
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: setup demo test check bench clean

setup:
	@bash scripts/setup.sh "$(VENV)"

demo: setup
	$(BIN)/lterror demo

test: setup
	$(BIN)/python -m pytest -q

check: setup
	$(BIN)/python -m pytest -q -m "not slow"

bench: setup
	$(BIN)/python benchmarks/analyze.py

clean:
	rm -rf "$(VENV)" build src/*.egg-info .pytest_cache
