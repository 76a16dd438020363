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
