"""Where renders run: one :class:`Executor` interface (:mod:`lterror.executors.base`), two
implementations: :class:`LocalExecutor` (worker processes on this machine, the default) and
:class:`~lterror.executors.dask.DaskExecutor` (a Dask distributed cluster; imported on use)."""

from lterror.executors.base import Executor, Job, Outcome, Task, default_workers, timeout_grace, usable_cores
from lterror.executors.local import LocalExecutor, set_parent_death_signal

__all__ = ["Executor", "Job", "LocalExecutor", "Outcome", "Task", "default_workers", "set_parent_death_signal",
           "timeout_grace", "usable_cores"]
