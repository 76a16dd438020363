#!/usr/bin/env bash
# The second environment, for the Cycles backend: bpy 4.5 (Blender as a Python module) pins
# numpy < 2, while the main .venv keeps current numpy; `make test` runs the Cycles tests here, so
# lterror is tested on both numpy lines. Reused while newer than pyproject.toml and this script.
# Only what the Cycles tests need: pytest, and Mitsuba (a main dependency) for the agreement test.
set -euo pipefail
venv="${1:-.venv-cycles}"
here="$(cd "$(dirname "$0")/.." && pwd)"
cd "$here"

stamp="$venv/.lterror-installed"
if [ -f "$stamp" ] && [ "$stamp" -nt pyproject.toml ] && [ "$stamp" -nt scripts/setup-cycles.sh ] \
    && [ "$stamp" -nt src/lterror/_kernel.c ] && [ "$stamp" -nt setup.py ]; then
    exit 0
fi
python3 -m venv "$venv"
"$venv/bin/python" -m pip install -q --upgrade pip
# bpy 4.5 wheels exist for Python 3.11 only
"$venv/bin/python" -m pip install -q -e ".[cycles]" "pytest>=7"
touch "$stamp"
