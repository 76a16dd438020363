"""Importing ``bpy`` (Blender as a Python module) only where it renders, and keeping its output
off the worker's stdout.

``import bpy`` takes about 0.5 s and 800 MB of libraries: the study reader only checks that the
package is installed (:func:`check_installed`, no import), so that the parent process never loads
Blender (which swallows SIGINT during a render and hangs in ``render`` after a ``fork``: workers
are spawned). bpy 4.5 needs numpy < 2, which is also checked without importing either.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import importlib.util
import os
import re
import sys

from lterror.errors import RenderError

#: the wheel line lterror is tested with (pyproject's ``cycles`` extra)
BPY_LINE = "4.5"
INSTALL = "pip install 'lterror[cycles]' (bpy==4.5.*, Python 3.11, numpy < 2; scripts/setup-cycles.sh)"


def check_installed() -> None:
    """Raise :class:`RenderError` with the install command when bpy cannot load here."""
    if importlib.util.find_spec("bpy") is None:
        raise RenderError(f"Blender's Python module bpy is not installed; install it: {INSTALL}")
    version = importlib.metadata.version("bpy")
    if not version.startswith(BPY_LINE + "."):
        raise RenderError(f"bpy {version} is installed; lterror's cycles renderer is measured on bpy "
                          f"{BPY_LINE}.x: {INSTALL}")
    numpy = importlib.metadata.version("numpy")
    if int(numpy.split(".")[0]) >= 2:
        raise RenderError(f"bpy {version} needs numpy < 2 but numpy {numpy} is installed; use a separate "
                          f"environment: {INSTALL}")


#: sys.path entries ``import bpy`` adds (its script folders, the user's add-on modules). A process
#: spawned by one that imported bpy inherits them, and there ``bpy/<version>/scripts/modules/bpy``
#: (Blender's Python half, which needs ``_bpy``) shadows the package: "No module named '_bpy'"
_BLENDER_PATHS = re.compile(r"[/\\](bpy[/\\]\d+\.\d+[/\\]scripts|\.config[/\\]blender)([/\\]|$)")


def _bpy():
    """``bpy``, imported on first use (in a worker), without the script folders an earlier
    process's ``import bpy`` may have left on an inherited ``sys.path``."""
    if "bpy" not in sys.modules:
        sys.path[:] = [p for p in sys.path if not _BLENDER_PATHS.search(p)]
    try:
        import bpy
    except ImportError as exc:
        raise RenderError(f"bpy cannot be imported ({exc}); install it: {INSTALL}") from None
    return bpy


def version() -> str:
    """``"cycles (blender 4.5.17 LTS)"``, from the installed package when bpy is not loaded."""
    if "bpy" in sys.modules:
        return f"cycles (blender {sys.modules['bpy'].app.version_string})"
    return f"cycles (bpy {importlib.metadata.version('bpy')})"


@contextlib.contextmanager
def silenced_stdout():
    """File descriptor 1 to /dev/null while Blender renders: each render prints about 50 lines
    from C code, which ``sys.stdout`` redirection does not catch (and which would interleave with
    the worker's own pipe)."""
    sys.stdout.flush()
    saved = os.dup(1)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(null)
