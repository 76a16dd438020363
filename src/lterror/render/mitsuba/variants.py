"""Mitsuba's variant: ``llvm_ad_rgb`` when a usable libLLVM was found (:mod:`lterror.render.llvm`),
else ``scalar_rgb`` with a one-line notice; and importing Mitsuba only after that check."""

from __future__ import annotations

import sys

from lterror.errors import RenderError
from lterror.render.base import OptionError
from lterror.render.llvm import LLVM_MIN_MAJOR, configure_llvm

VARIANTS = ("auto", "llvm_ad_rgb", "scalar_rgb")


_NOTICE_SHOWN = False


def _mitsuba():
    """Import Mitsuba with a checked libLLVM and a silent logger; returns ``(mi, dr)``."""
    configure_llvm()
    import drjit as dr
    import mitsuba as mi

    return mi, dr


def select_variant(requested: str = "auto") -> str:
    """Set and return the Mitsuba variant for ``requested`` (``auto``, ``llvm_ad_rgb``,
    ``scalar_rgb``). ``auto`` uses ``llvm_ad_rgb`` when a usable libLLVM was found, else falls back
    to ``scalar_rgb`` with a one-line notice on stderr.

    Raises
    ------
    RenderError
        ``llvm_ad_rgb`` was asked for explicitly but cannot run on this machine.
    """
    global _NOTICE_SHOWN
    if requested not in VARIANTS:
        raise OptionError("variant", f"variant = {requested!r} is not allowed; allowed values: {', '.join(VARIANTS)}")
    status = configure_llvm()
    mi, dr = _mitsuba()
    variant = "scalar_rgb" if requested == "scalar_rgb" else "llvm_ad_rgb"
    if variant == "llvm_ad_rgb":
        problem = None
        if not status.usable:
            problem = status.reason
        elif "llvm_ad_rgb" not in mi.variants():
            problem = "this Mitsuba build has no llvm_ad_rgb variant"
        elif not dr.has_backend(dr.JitBackend.LLVM):
            problem = f"Dr.Jit could not initialise its LLVM backend with {status.path}"
        if problem:
            if requested == "llvm_ad_rgb":
                raise RenderError(f"variant = 'llvm_ad_rgb' cannot run here: {problem}; install "
                                  f"libLLVM >= {LLVM_MIN_MAJOR} (Debian/Ubuntu: apt-get install libllvm19) "
                                  "or set DRJIT_LIBLLVM_PATH to it, or use variant = 'scalar_rgb'")
            if not _NOTICE_SHOWN:
                print(f"lterror: mitsuba uses scalar_rgb (slower): {problem}; install libLLVM >= "
                      f"{LLVM_MIN_MAJOR} (apt-get install libllvm19) for llvm_ad_rgb", file=sys.stderr)
                _NOTICE_SHOWN = True
            variant = "scalar_rgb"
    if mi.variant() != variant:
        mi.set_variant(variant)
    # Mitsuba logs to stdout in colour; errors still arrive as Python exceptions
    mi.logger().clear_appenders()
    return variant
