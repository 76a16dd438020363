#!/usr/bin/env bash
# Set up everything lterror needs: system packages (when run as root), a virtual environment,
# the package with its test extras, and pyluxcore without its CUDA-only dependency.
set -euo pipefail
venv="${1:-.venv}"
here="$(cd "$(dirname "$0")/.." && pwd)"
cd "$here"

# System packages: libLLVM >= 17 for Mitsuba's fast llvm variant, Chromium for the report's browser test,
# gcc and the Python headers for the fused analysis passes.
need=()
ls /usr/lib/*/libLLVM-19.so* >/dev/null 2>&1 || ls /usr/lib/*/libLLVM.so.19* >/dev/null 2>&1 || need+=(libllvm19)
command -v chromium >/dev/null 2>&1 || need+=(chromium)
# a C compiler and the Python headers build the analysis's fused passes (lterror._kernel)
command -v gcc >/dev/null 2>&1 || need+=(gcc)
python3 -c 'import os, sysconfig; raise SystemExit(not os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h")))' \
    || need+=(python3-dev)
if [ "${#need[@]}" -gt 0 ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "setup: installing system packages: ${need[*]}"
        export DEBIAN_FRONTEND=noninteractive
        for attempt in 1 2 3; do  # a mirror's passing hiccup should not fail the whole set-up
            if apt-get update -qq >/dev/null && apt-get install -y -qq "${need[@]}" >/dev/null; then
                break
            fi
            [ "$attempt" = 3 ] && { echo "setup: apt-get could not install ${need[*]}" >&2; exit 1; }
            sleep 5
        done
    else
        echo "setup: optional system packages missing: ${need[*]} (install them with apt-get as root;" \
             "without libllvm19 Mitsuba falls back to its slower scalar variant, without chromium the" \
             "browser test of the report is skipped, without gcc and the Python headers the analysis" \
             "runs its numpy passes, about 1.3 times slower)" >&2
    fi
fi

# Python writes no bytecode where PYTHONDONTWRITEBYTECODE is set (many containers and CI machines
# set it), and pip compiles none for an editable install: lterror's own modules would then be
# compiled from source at every command's start, 0.1 s of `lterror analyze`'s 3 s at 400 x 512^2
# (measured). Compiled here, and again whenever set-up runs (up to date: no work); a module edited
# later is compiled in memory until then, as Python always does with a stale cache.
compile_sources() {
    "$venv/bin/python" -m compileall -q src/lterror >/dev/null
}

stamp="$venv/.lterror-installed"
# the fused kernel (src/lterror/_kernel.c) is compiled by the editable install: rebuilt when it changes
if [ -f "$stamp" ] && [ "$stamp" -nt pyproject.toml ] && [ "$stamp" -nt scripts/setup.sh ] \
    && [ "$stamp" -nt src/lterror/_kernel.c ] && [ "$stamp" -nt setup.py ] && compgen -G "src/lterror/_kernel*.so" >/dev/null; then
    compile_sources
    exit 0
fi
python3 -m venv "$venv"
"$venv/bin/python" -m pip install -q --upgrade pip
"$venv/bin/python" -m pip install -q -e ".[test]"
# pyluxcore declares nvidia-cuda-nvrtc-cu12 (212 MB, proprietary) as a hard dependency, although CPU
# rendering never loads it: install the wheel alone.
"$venv/bin/python" -m pip install -q --no-deps "pyluxcore==2.11.2"
touch "$stamp"
compile_sources
