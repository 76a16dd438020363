"""lterror: quantify the error of light transport algorithms.

Implements Celarek, Jakob, Wimmer and Lehtinen, "Quantifying the Error of Light Transport
Algorithms" (EGSR 2019): from N short, independent renderings, the expected MSE and its variance,
the per-pixel standard deviation image and the error spectrum ensemble.

>>> import lterror
>>> d = lterror.analyze("runs/", reference="reference.exr")   # doctest: +SKIP
>>> d.label, d.mse_ci95                                         # doctest: +SKIP

The names below are loaded on first use (PEP 562), so that importing a light part of the package
(``lterror.errors``, the command line's entry point) does not load numpy: the ``lterror`` command
sets up numpy's BLAS before it is loaded (:func:`lterror.cli.run`).
"""

from __future__ import annotations

import importlib
import sys
import types

from lterror.errors import InputError, LterrorError, LterrorWarning, RenderError, StudyError

__version__ = "0.1.0"

#: the public names that live in the heavier modules, and those modules
_LAZY = {"analyze": "lterror.analysis", "convergence": "lterror.convergence", "Descriptor": "lterror.descriptor",
         "load": "lterror.descriptor", "bias_map": "lterror.maps", "winner_map": "lterror.maps"}

__all__ = ["Descriptor", "InputError", "LterrorError", "LterrorWarning", "RenderError", "StudyError", "analyze",
           "bias_map", "convergence", "load", "winner_map"]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'lterror' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # once: later lookups do not come here
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


class _Package(types.ModuleType):
    """The package's module type: ``lterror.convergence`` is the function
    (:func:`lterror.convergence.convergence`) even after its module is loaded, which would set the
    package's attribute to the module (as the eager ``from ... import`` of earlier versions gave)."""

    def __setattr__(self, name, value):
        if name in _LAZY and isinstance(value, types.ModuleType):
            return  # the submodule of the same name stays in sys.modules only
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
