"""The executor interface: what the runner (:mod:`lterror.runner`) asks of the place renders run.

- :meth:`Executor.register` a :class:`Job` (one scene with one algorithm: what a worker loads once),
- :meth:`Executor.submit` :class:`Task` s (one seed at one spp, written to one EXR or, for
  calibration, discarded) and iterate :meth:`Executor.as_completed` for their :class:`Outcome` s
  (tasks submitted while iterating are picked up: that is how failed runs are retried),
- :meth:`Executor.broadcast` one task to every worker at once (budget calibration measures under
  the same concurrency as the runs),
- :meth:`Executor.check_folder` that every worker can write the study folder (a no-op on one machine).

Two implementations: :class:`lterror.executors.local.LocalExecutor` (worker processes on this
machine, the default) and :class:`lterror.executors.dask.DaskExecutor` (a Dask cluster).
"""

from __future__ import annotations

import abc
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

__all__ = ["Executor", "Job", "Outcome", "Task", "default_workers", "timeout_grace", "usable_cores"]


@dataclass(frozen=True)
class Job:
    """One (scene, algorithm) a worker loads once.

    ``scene`` is a :class:`lterror.study.SceneSpec` (built-in scenes are rebuilt in the worker from
    their name and parameters, which is cheaper than pickling meshes); ``resolution`` is
    ``(width, height)`` or None to keep a scene file's own.
    """

    key: str
    renderer: str
    scene: Any
    algorithm: dict[str, Any]
    resolution: tuple[int, int] | None
    threads: int
    #: False where a render's seconds are recorded but never compared (a study's reference runs):
    #: then no untimed render at each new budget first, which for a high-budget reference would
    #: cost a whole extra reference render per worker
    timed: bool = True


@dataclass(frozen=True)
class Task:
    """Render ``job`` once with ``seed`` and ``spp``; write the image to ``out`` (None: discard)."""

    job: str
    seed: int
    spp: int
    out: str | None = None
    tag: Any = None


@dataclass
class Outcome:
    """What came back for a task: the render's measurements, or ``error`` (then ``ok`` is False)."""

    task: Task
    ok: bool
    seconds: float | None = None
    cpu_seconds: float | None = None
    threads: int | None = None
    spp: int | None = None
    version: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    error: str | None = None
    #: which worker rendered it (a local worker's index, a Dask worker's address)
    worker: int | str | None = None
    #: the host it was rendered on (None: this one)
    host: str | None = None
    #: the image could not be written because the disk is full: the study cannot go on
    disk_full: bool = False
    #: the worker cannot reach the study folder (no shared file system): the study cannot go on
    unreachable: bool = False


def timeout_grace(timeout: float) -> float:
    """What a render gets beyond its ``timeout`` before its worker is stopped: writing the image
    and the reply; also long enough that the command backend's own (clearer) timeout fires first."""
    return 2.0 + 0.1 * float(timeout)


def usable_cores() -> int:
    """CPU cores this process may use (affinity mask, not the machine's total)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def default_workers(threads: int) -> int:
    """Enough workers to fill the cores with ``threads`` threads per run."""
    return max(1, usable_cores() // max(1, threads))


class Executor(abc.ABC):
    """The interface the runner uses; see the module docstring."""

    n_workers: int

    @abc.abstractmethod
    def register(self, job: Job) -> None: ...

    @abc.abstractmethod
    def submit(self, task: Task) -> None: ...

    @abc.abstractmethod
    def as_completed(self) -> Iterator[Outcome]: ...

    @abc.abstractmethod
    def broadcast(self, task: Task) -> list[Outcome]: ...

    @abc.abstractmethod
    def close(self) -> None: ...

    def check_folder(self, folder: Path) -> None:
        """Raise :class:`~lterror.errors.StudyError` unless every worker can write in ``folder``
        (the runs' files are written by the workers). Workers on this machine always can."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

