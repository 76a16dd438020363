"""Loading ``pyluxcore`` quietly and safely, and LuxCore's log.

The package's ``__init__`` prints to stdout and loads ``libtbbmalloc_proxy`` globally, after which
importing Mitsuba in the same process aborts it: the extension module is loaded directly. LuxCore
has one log handler per process; its lines are kept numbered, so that a render session quotes only
the lines logged since it began (:func:`log_mark`, :func:`recent_log`), never another session's.
"""

from __future__ import annotations

import atexit
import collections
import glob
import importlib.machinery
import importlib.util
import os
import threading

from lterror.errors import RenderError

_LUX = None
#: (number, line) of LuxCore's recent log lines, numbered from 0 in the order logged
_LOG: collections.deque[tuple[int, str]] = collections.deque(maxlen=400)
_LOG_LOCK = threading.Lock()
_NEXT = 0


def _log_handler(message: str) -> None:
    global _NEXT
    with _LOG_LOCK:
        _LOG.append((_NEXT, str(message).rstrip()))
        _NEXT += 1


def log_mark() -> int:
    """The number the next log line gets: pass it to :func:`recent_log` to quote only what is
    logged from now on."""
    with _LOG_LOCK:
        return _NEXT


def recent_log(since: int = 0, n: int = 6) -> str:
    """The last ``n`` non-empty log lines numbered ``since`` or later, joined by `` | ``."""
    with _LOG_LOCK:
        lines = [line for i, line in _LOG if i >= since and line][-n:]
    return " | ".join(lines)


def _unregister_log_handler() -> None:
    if _LUX is not None:
        _LUX.SetLogHandler(None)


def _pyluxcore():
    """The ``pyluxcore`` extension module, loaded without the package's ``__init__``.

    The package's ``__init__`` prints to stdout and loads ``libtbbmalloc_proxy`` globally, after
    which importing Mitsuba in the same process aborts it; the extension itself finds its
    libraries through its RPATH. Initialised once with a log handler that keeps the recent log.

    Raises
    ------
    RenderError
        pyluxcore is not installed or cannot be loaded.
    """
    global _LUX
    if _LUX is not None:
        return _LUX
    spec = importlib.util.find_spec("pyluxcore")
    if spec is None or not spec.submodule_search_locations:
        raise RenderError("pyluxcore is not installed: pip install pyluxcore==2.11.2 --no-deps "
                          "(see docs/luxcore.md; scripts/setup.sh does this)")
    found = []
    for d in spec.submodule_search_locations:
        found += sorted(glob.glob(os.path.join(d, "pyluxcore*.so")) + glob.glob(os.path.join(d, "pyluxcore*.pyd")))
    if not found:
        raise RenderError(f"pyluxcore at {list(spec.submodule_search_locations)} has no extension module; "
                          "reinstall it: pip install --no-deps --force-reinstall pyluxcore==2.11.2")
    name = "pyluxcore.pyluxcore"
    try:
        loader = importlib.machinery.ExtensionFileLoader(name, found[0])
        mod = importlib.util.module_from_spec(importlib.util.spec_from_file_location(name, found[0], loader=loader))
        loader.exec_module(mod)
    except ImportError as exc:
        raise RenderError(f"cannot load pyluxcore from {found[0]}: {exc}; reinstall it: "
                          "pip install --no-deps --force-reinstall pyluxcore==2.11.2") from None
    mod.Init(_log_handler)
    _LUX = mod
    atexit.register(_unregister_log_handler)
    return mod
