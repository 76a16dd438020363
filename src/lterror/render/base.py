"""The one small interface every renderer backend implements.

A backend object lives in one worker process and serves one (scene, algorithm) pair: it loads the
scene once (:meth:`RenderBackend.prepare`), renders an untimed warm-up, then renders many seeds.
The study runner never needs to know which renderer is behind it.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from lterror.errors import RenderError


@dataclass
class RenderResult:
    """One finished run.

    image : float32 ``(H, W, 3)`` linear radiance, first row on top, no tone mapping, no filter
        beyond the pixel box.
    seconds : wall time of the render call alone (what the run's ``seconds`` in the manifest is).
    cpu_seconds : CPU time the render used (process CPU time for in-process renderers, child CPU
        time for command-line renderers).
    threads : threads the render used.
    spp : the budget actually rendered (a backend may overshoot the request: record the real one).
    extra : backend-specific facts to record in the manifest (e.g. burn-in spp and seconds).
    """

    image: np.ndarray
    seconds: float
    cpu_seconds: float
    threads: int
    spp: int
    extra: dict[str, Any] = field(default_factory=dict)


class RenderBackend(abc.ABC):
    """A renderer behind lterror's study runner.

    Subclasses set :attr:`name` and implement the abstract methods. ``algorithm`` is the study's
    ``[[algorithm]]`` table as a dict (``name``, ``renderer``, ``integrator``, ``sampler``,
    ``max_depth``, ``spp`` or ``target_seconds``, and renderer-specific keys). ``scene`` is either a
    built-in :class:`lterror.scenes.Scene` or a :class:`pathlib.Path` to the renderer's own scene
    file.
    """

    name: ClassVar[str]
    #: keys of an ``[[algorithm]]`` table this backend understands (beyond the common ones)
    option_keys: ClassVar[frozenset[str]] = frozenset()
    #: whether the worker renders each new budget once, untimed, before timing it (Dr.Jit may
    #: compile a kernel per budget); off for backends whose every run starts from scratch
    warm_per_budget: ClassVar[bool] = True

    @classmethod
    @abc.abstractmethod
    def validate(cls, algorithm: dict[str, Any], *, threads: int = 1) -> None:
        """Raise :class:`lterror.errors.StudyError` naming the key and the allowed values.

        ``threads`` is the study's threads per run, for options that only work with some counts.
        """

    @classmethod
    def check_available(cls) -> None:
        """Raise :class:`lterror.errors.RenderError` with the install command when the renderer
        cannot run on this machine (its package is missing or does not load). Called when a study
        is read, so that a missing renderer is one message instead of a failure of every run."""

    @classmethod
    @abc.abstractmethod
    def version(cls) -> str:
        """Renderer name and version, e.g. ``"mitsuba 3.6.4 (llvm_ad_rgb)"``."""

    @abc.abstractmethod
    def prepare(self, scene: Any, algorithm: dict[str, Any], *, resolution: tuple[int, int],
                threads: int) -> None:
        """Load the scene for this algorithm once; ``resolution`` is ``(width, height)``."""

    def warmup(self) -> None:
        """Render once, untimed, so JIT compilation and caches do not count in the first run."""
        self.render(seed=0, spp=1)

    @abc.abstractmethod
    def render(self, *, seed: int, spp: int) -> RenderResult:
        """Render one independent run with this seed and budget."""

    def close(self) -> None:
        """Release the renderer's resources."""

    def abort(self) -> None:
        """Kill at once whatever the backend runs outside this process and remove its temporary
        files. Called from another thread when the worker is being stopped (it exits right after),
        possibly in the middle of :meth:`render`; in-process renderers have nothing to do."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def check_scene(scene: Any) -> None:
    """Refuse a neutral scene whose meshes name a material it does not define."""
    for m in scene.meshes:
        if m.material not in scene.materials:
            raise RenderError(f"scene {scene.name!r}: mesh {m.name!r} uses material {m.material!r}, "
                              f"which is not in the scene's materials ({', '.join(scene.materials)})")
