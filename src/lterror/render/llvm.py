"""Which libLLVM Dr.Jit loads, found before ``drjit`` is imported.

Mitsuba 3's ``llvm_ad_rgb`` variant (2-3x faster than ``scalar_rgb`` on a CPU) needs libLLVM 17 or
newer. Dr.Jit loads libLLVM when ``drjit`` is imported and, with LLVM 15 (Debian 12), the process
aborts at the first render (``LLVM ERROR: Cannot select ... fminimum``), which cannot be caught. So
the library is checked first (:func:`configure_llvm`): the one named by ``DRJIT_LIBLLVM_PATH`` if
set, else the newest system libLLVM >= 17, which is then pinned through ``DRJIT_LIBLLVM_PATH``.

Shared by the Mitsuba backend (before it imports Mitsuba) and the command backend (which passes the
chosen library to a renderer's process, e.g. the ``mitsuba`` command). Imports nothing of Dr.Jit.
"""

from __future__ import annotations

import ctypes
import glob
import os
import re
import sys
from dataclasses import dataclass

__all__ = ["LLVM_MIN_MAJOR", "LLVMStatus", "configure_llvm", "find_llvm", "llvm_library_version"]

LLVM_MIN_MAJOR = 17
#: Debian/Ubuntu's libllvm19 package; preferred when present
PREFERRED_LLVM = ("/usr/lib/x86_64-linux-gnu/libLLVM-19.so.1", "/usr/lib/x86_64-linux-gnu/libLLVM-19.so",
                  "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
LLVM_GLOBS = ("/usr/lib/x86_64-linux-gnu/libLLVM*.so*", "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
              "/usr/lib/llvm-*/lib/libLLVM*.so*", "/usr/local/lib/libLLVM*.so*", "/usr/lib/wsl/lib/libLLVM*.so*")


@dataclass(frozen=True)
class LLVMStatus:
    """Which libLLVM Dr.Jit uses (or would use) and whether ``llvm_ad_rgb`` may run on it."""

    usable: bool
    path: str | None
    version: int | None
    reason: str


def llvm_library_version(path: str) -> int | None:
    """Major version of a libLLVM shared library, from its (resolved) file name or, failing
    that, from ``LLVMGetVersion`` (LLVM >= 16); ``None`` if unknown."""
    for name in (os.path.basename(path), os.path.basename(os.path.realpath(path))):
        m = re.match(r"libLLVM(?:-(\d+)|\.so\.(\d+))", name)
        if m:
            return int(m.group(1) or m.group(2))
    try:
        lib = ctypes.CDLL(path, mode=os.RTLD_LOCAL)
        get = lib.LLVMGetVersion
    except (OSError, AttributeError):
        return None  # not loadable, or older than 16 (no LLVMGetVersion)
    major, minor, patch = ctypes.c_uint(), ctypes.c_uint(), ctypes.c_uint()
    get(ctypes.byref(major), ctypes.byref(minor), ctypes.byref(patch))
    return int(major.value)


def _loaded_llvm() -> str | None:
    try:
        with open("/proc/self/maps") as fh:
            for line in fh:
                part = line.split()[-1]
                if "/libLLVM" in part:
                    return part
    except OSError:
        pass
    return None


def find_llvm() -> LLVMStatus:
    """Find the libLLVM Dr.Jit will load, without side effects."""
    if "drjit" in sys.modules:
        loaded = _loaded_llvm()
        if loaded is None:
            return LLVMStatus(False, None, None, "drjit was imported without any libLLVM")
        v = llvm_library_version(loaded)
        ok = v is not None and v >= LLVM_MIN_MAJOR
        return LLVMStatus(ok, loaded, v, f"drjit already loaded {loaded} (LLVM {v})")
    env = os.environ.get("DRJIT_LIBLLVM_PATH", "")
    if env:
        if not os.path.exists(env):
            return LLVMStatus(False, env, None, f"DRJIT_LIBLLVM_PATH={env} does not exist")
        v = llvm_library_version(env)
        ok = v is not None and v >= LLVM_MIN_MAJOR
        return LLVMStatus(ok, env, v, f"DRJIT_LIBLLVM_PATH={env} (LLVM {v})")
    candidates = [p for p in PREFERRED_LLVM if os.path.exists(p)]
    for pattern in LLVM_GLOBS:
        candidates += sorted(glob.glob(pattern))
    best: tuple[int, str] | None = None
    for p in candidates:
        v = llvm_library_version(p)
        if v is not None and v >= LLVM_MIN_MAJOR and (best is None or v > best[0]):
            best = (v, p)
    if best is None:
        found = sorted({f"{os.path.basename(p)}" for p in candidates}) or ["none"]
        return LLVMStatus(False, None, None, f"no libLLVM >= {LLVM_MIN_MAJOR} found (found: "
                          f"{', '.join(found)})")
    return LLVMStatus(True, best[1], best[0], f"{best[1]} (LLVM {best[0]})")


_LLVM_STATUS: LLVMStatus | None = None


def configure_llvm() -> LLVMStatus:
    """Detect libLLVM once per process and pin the chosen library via ``DRJIT_LIBLLVM_PATH``.

    Must run before ``drjit`` is first imported to have any effect on which library is loaded;
    the Mitsuba backend calls it before importing Mitsuba.
    """
    global _LLVM_STATUS
    if _LLVM_STATUS is None:
        status = find_llvm()
        if status.usable and "drjit" not in sys.modules and not os.environ.get("DRJIT_LIBLLVM_PATH"):
            os.environ["DRJIT_LIBLLVM_PATH"] = status.path
        _LLVM_STATUS = status
    return _LLVM_STATUS
