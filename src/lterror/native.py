"""The compiled fused passes of the analysis (``lterror._kernel``, built from ``_kernel.c`` at
install), or None where they are not built or ``LTERROR_NO_KERNEL=1`` asks for the numpy code.

Every caller keeps its numpy implementation beside the fused one: it is the reference the fused
passes are tested against (tests/test_native.py) and what runs without a C compiler."""

from __future__ import annotations

import os


def _load():
    if os.environ.get("LTERROR_NO_KERNEL", "") not in ("", "0"):
        return None
    try:
        from lterror import _kernel
    except ImportError:
        return None
    return _kernel


#: the ``lterror._kernel`` module, or None
kernel = _load()


def describe() -> str:
    """One line for ``lterror --version``-like reports and the benchmark."""
    if kernel is not None:
        return "fused passes (lterror._kernel)"
    if os.environ.get("LTERROR_NO_KERNEL", "") not in ("", "0"):
        return "numpy passes (LTERROR_NO_KERNEL is set)"
    return "numpy passes (lterror._kernel is not built: reinstall with a C compiler)"
