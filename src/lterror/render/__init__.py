"""Renderer backends behind one interface (:class:`lterror.render.base.RenderBackend`)."""

from __future__ import annotations

from lterror.errors import StudyError
from lterror.render.base import RenderBackend, RenderResult

#: renderer name in a study file -> "module:Class"; imported lazily so that a missing optional
#: renderer only fails when a study asks for it
BACKENDS = {
    "mitsuba": "lterror.render.mitsuba:MitsubaBackend",
    "command": "lterror.render.command:CommandBackend",
    "luxcore": "lterror.render.luxcore:LuxCoreBackend",
    "cycles": "lterror.render.cycles:CyclesBackend",
}


def get_backend(name: str) -> type[RenderBackend]:
    """The backend class for a study's ``renderer`` value."""
    import importlib

    if name not in BACKENDS:
        raise StudyError(f"renderer = {name!r} is not known; allowed values: {', '.join(sorted(BACKENDS))}")
    module, cls = BACKENDS[name].split(":")
    return getattr(importlib.import_module(module), cls)


__all__ = ["BACKENDS", "RenderBackend", "RenderResult", "get_backend"]
