"""The ``lterror`` command line: parses options and calls the Python API, nothing more.

Each sub-command lives in its own module of this package and is registered in ``_COMMANDS``.
Errors that the user can fix (:class:`lterror.errors.LterrorError`) are printed as one message
and a non-zero exit status, never as a traceback.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import sqlite3
import sys
import warnings

import click

from lterror.errors import LterrorError, LterrorWarning

# (module, attribute) of each sub-command
_COMMANDS = [
    ("lterror.cli.analyze", "analyze"),
    ("lterror.cli.analyze", "example"),
    ("lterror.cli.report", "plot"),
    ("lterror.cli.report", "report"),
    ("lterror.cli.generate", "generate"),
    ("lterror.cli.generate", "demo"),
    ("lterror.cli.reproduce", "reproduce"),
    ("lterror.cli.convergence", "convergence"),
    ("lterror.cli.compare", "compare"),
    ("lterror.cli.plan", "plan"),
]
# (module, attribute) of each ``lterror plot`` sub-command defined outside cli/report.py
_PLOT_COMMANDS = [("lterror.cli.maps", name) for name in ("winner", "bias", "spectrum_2d", "local_ese")]


def _os_error_message(exc: OSError) -> str:
    """One line for an operating-system error the code did not turn into its own message: the
    file, what the system said, and the usual remedy."""
    import errno

    what = exc.strerror or str(exc)
    remedy = {errno.ENOSPC: "free disk space or choose another output folder",
              errno.EDQUOT: "free disk space or choose another output folder",
              errno.EROFS: "the file system is read-only: choose a writable output folder",
              errno.EACCES: "check its permissions or choose another folder",
              errno.EPERM: "check its permissions or choose another folder",
              errno.ENOENT: "check the path",
              errno.ENOTDIR: "a part of the path is a file, not a folder: check the path",
              errno.EISDIR: "it is a folder: give a file",
              errno.EEXIST: "it exists already: choose another name"}.get(exc.errno, "")
    # without a file name (a write to stdout, say) the message is the system's alone
    where = f"{exc.filename}: " if exc.filename is not None else ""
    return f"{where}{what}" + (f"; {remedy}" if remedy else "")


@contextlib.contextmanager
def _warnings_as_lines():
    """Print each :class:`LterrorWarning` as one ``lterror: warning:`` line on stderr."""
    previous = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, LterrorWarning):
            click.echo(f"lterror: warning: {message}", err=True)
        else:
            previous(message, category, filename, lineno, file, line)

    with warnings.catch_warnings():
        warnings.simplefilter("always", LterrorWarning)
        warnings.showwarning = show
        try:
            yield
        finally:
            warnings.showwarning = previous


class _Group(click.Group):
    def invoke(self, ctx):
        try:
            with _warnings_as_lines():
                return super().invoke(ctx)
        except LterrorError as exc:
            click.echo(f"lterror: error: {exc}", err=True)
            ctx.exit(exc.exit_code)
        except KeyboardInterrupt:
            click.echo("lterror: interrupted", err=True)
            ctx.exit(130)
        except OSError as exc:  # a disk or permission fault no layer below turned into a message
            click.echo(f"lterror: error: {_os_error_message(exc)}", err=True)
            ctx.exit(2)
        except sqlite3.OperationalError as exc:
            click.echo(f"lterror: error: the study manifest could not be written or read ({exc}); free "
                       "disk space or check the folder's permissions, then run the command again", err=True)
            ctx.exit(2)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="lterror")
def main() -> None:
    """Quantify the error of light transport algorithms from many short, independent renderings.

    Implements Celarek, Jakob, Wimmer and Lehtinen, "Quantifying the Error of Light Transport
    Algorithms" (EGSR 2019): expected MSE and its variance, per-pixel standard deviation, and the
    error spectrum ensemble.
    """


for _module, _attr in _COMMANDS:
    main.add_command(getattr(importlib.import_module(_module), _attr))
for _module, _attr in _PLOT_COMMANDS:
    main.commands["plot"].add_command(getattr(importlib.import_module(_module), _attr))


#: the variables OpenBLAS takes its thread count from, in its order of precedence
_BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")


def one_blas_thread() -> None:
    """Load numpy with OpenBLAS on one thread, unless numpy is loaded already or the user set its
    thread count (``OPENBLAS_NUM_THREADS``, ``GOTO_NUM_THREADS`` or ``OMP_NUM_THREADS``).

    lterror's commands run BLAS on one thread (their own threads do the work:
    :func:`lterror.analysis.kernel.single_threaded_blas`), but OpenBLAS starts one thread per
    core when numpy loads, and each spins for about 0.1 s waiting for work that never comes:
    measured, 0.1 s of the other core's CPU per ``lterror analyze`` on the 2-core VM (perf:
    ``blas_thread_server``). The variable stays set, so the processes lterror starts (renderers,
    Dask's local workers, which set it themselves) see it too."""
    if "numpy" in sys.modules or any(os.environ.get(name) for name in _BLAS_THREAD_VARIABLES):
        return
    os.environ["OPENBLAS_NUM_THREADS"] = "1"


def run() -> None:
    """The ``lterror`` command (the installed script): :func:`main`, then the process ends
    without the interpreter's teardown (:func:`_leave`). Call :func:`main` to stay in Python.
    numpy is loaded with BLAS on one thread (:func:`one_blas_thread`)."""
    one_blas_thread()
    try:
        main()  # click's standalone mode ends with SystemExit, also on success
        code = 0
    except SystemExit as exc:
        code = exc.code
    if code is None:
        code = 0
    if not isinstance(code, int):
        raise SystemExit(code)  # a message for Python to print, as it would
    _leave(code)


def _leave(code: int) -> None:
    """End the process with exit status ``code`` after what the interpreter's exit does first:
    join the threads that are not daemons (``threading._shutdown``, which also runs the thread
    pools' exit hooks), run the :mod:`atexit` functions and flush stdout and stderr; then
    ``os._exit``, skipping the teardown that frees every object and module one by one. That
    teardown does nothing a finished command needs (its files are closed, its outputs renamed
    into place) and took 40-45 ms after ``lterror analyze`` (370 modules, 32 000 objects),
    measured on the 2-core VM. Where CPython's hooks are missing, the ordinary exit."""
    import atexit
    import threading

    shutdown, exit_functions = getattr(threading, "_shutdown", None), getattr(atexit, "_run_exitfuncs", None)
    if shutdown is None or exit_functions is None:
        sys.exit(code)
    shutdown()
    exit_functions()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: nothing more can reach it
            code = code or 120  # what Python's own exit returns when stdout cannot be flushed
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    run()
