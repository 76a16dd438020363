# Two entry points for a fresh clone: `make demo` (the main job) and `make test` (the whole suite).
# Both run scripts/setup.sh first, which creates .venv and installs what the project needs.
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: setup demo test bench clean

setup:
	@bash scripts/setup.sh "$(VENV)"

demo: setup
	$(BIN)/lterror demo

test: setup
	$(BIN)/python -m pytest -q

bench: setup
	$(BIN)/python benchmarks/analyze.py

clean:
	rm -rf "$(VENV)" build src/*.egg-info .pytest_cache
