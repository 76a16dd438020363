"""Exceptions lterror raises for problems the user can fix.

Every message names the file or option at fault and says what to do. The command line prints
the message and exits non-zero; the Python API lets the exception propagate.
"""

from __future__ import annotations


class LterrorError(Exception):
    """Base class of all errors that carry a user-facing message."""

    exit_code = 2


class InputError(LterrorError, ValueError):
    """An input image, run set, reference or metadata cannot be used as given."""


class StudyError(LterrorError, ValueError):
    """A study file or a study directory is invalid or inconsistent."""


class RenderError(LterrorError, RuntimeError):
    """A renderer failed or is not usable on this machine."""


class ClusterError(LterrorError, RuntimeError):
    """A Dask cluster cannot be reached or has no workers (``--dask``, ``--dask-scheduler-file``)."""


class LterrorWarning(UserWarning):
    """Something the user should know that does not stop the work (a pair left out, a study still
    being generated, a figure that could not be drawn). The command line prints each one as
    ``lterror: warning: ...`` on stderr; the Python API issues it through :mod:`warnings`."""


def warn(message: str) -> None:
    """Issue an :class:`LterrorWarning` (shown by the CLI as one line, by Python as a warning)."""
    import warnings

    warnings.warn(message, LterrorWarning, stacklevel=3)
