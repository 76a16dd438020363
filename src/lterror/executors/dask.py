"""Renders on a Dask distributed cluster, behind the :class:`~lterror.executors.base.Executor` interface.

One Dask task per run (the seed is its argument). Inside each Dask worker thread the task hands
the run to a :class:`~lterror.executors.local.LocalExecutor` with one render process, owned by a
long-lived thread of that worker (a *render host*, one per Dask worker thread and executor
session). So everything the local workers do holds on the cluster unchanged:

- the render process keeps its loaded backends between tasks (up to two: a study mixing Mitsuba
  and LuxCore reloads nothing); tasks are submitted in study order (job by job) and Dask runs
  independent tasks first in, first out, so a worker moves from one job to the next and loads each
  about once, as locally;
- a render that outlasts the algorithm's ``timeout`` is stopped by killing the render process
  (a thread cannot be cancelled, neither by Dask nor by Python); the task then returns a failed
  :class:`~lterror.executors.base.Outcome` and the runner retries it with the same seed;
- a renderer crash kills only the render process; a Dask worker that dies (SIGKILL, a node lost)
  takes its render process with it (``PR_SET_PDEATHSIG``), and the scheduler runs the task again
  elsewhere with the same arguments, so with the same seed; the client records a run once, from
  the task's one result, and the image is written atomically, so a run rendered twice is still one
  file and one manifest row.

The client alone writes the manifest; the workers write the runs' images into the study folder,
which must be on a file system every worker shares (:meth:`DaskExecutor.check_folder`, at start;
a worker that joins later and cannot see the folder fails its task with ``unreachable``, which
stops the study with a clear error).

:func:`dask_client` turns the command line's ``--dask local:K`` / ``--dask ADDRESS`` /
``--dask-scheduler-file F`` into a :class:`distributed.Client`.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import queue
import socket
import tempfile
import threading
import uuid
from pathlib import Path
from typing import Any, Iterator

from lterror.errors import ClusterError, StudyError
from lterror.executors.base import Executor, Job, Outcome, Task

__all__ = ["DaskExecutor", "dask_client", "parse_dask"]

#: how long the executor waits for a first worker (a batch scheduler may start them later)
WORKER_WAIT = 600.0

# ---------------------------------------------------------------------------------------------
# worker side (these run inside Dask worker processes)

#: (session, Dask worker thread) -> its render host; one per executor session and thread
_HOSTS: dict[tuple[str, int], "_RenderHost"] = {}
_HOSTS_LOCK = threading.Lock()


def _allow_children() -> None:
    """A Dask worker process is a daemonic multiprocessing process, which multiprocessing forbids
    to start processes of its own; the flag only guards that (the nanny, not it, stops the worker)."""
    import multiprocessing as mp

    proc = mp.current_process()
    if proc.daemon:
        proc._config["daemon"] = False  # noqa: SLF001 - the documented property refuses a started process


class _RenderHost:
    """A one-process :class:`LocalExecutor` served by one long-lived thread.

    The render process is started, and replaced after a crash or timeout, from this thread only: a
    process's parent-death signal follows the thread that started it, and Dask's task threads are
    not promised to live as long as the worker.
    """

    def __init__(self):
        self._requests: queue.SimpleQueue = queue.SimpleQueue()
        self._executor = None
        self._busy = False
        self._thread = threading.Thread(target=self._serve, name="lterror-render-host", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        from lterror.executors.local import LocalExecutor, _format_error

        try:
            while True:
                item = self._requests.get()
                if item is None:
                    return
                job, task, reply = item
                try:
                    if self._executor is None:
                        _allow_children()
                        self._executor = LocalExecutor(1)
                    self._executor.register(job)
                    self._executor.submit(task)
                    self._busy = True
                    outcome = next(iter(self._executor.as_completed()))
                except BaseException as exc:  # never leave the waiting task without an answer
                    outcome = Outcome(task, False, error=f"the render host failed: {_format_error(exc)}")
                finally:
                    self._busy = False
                reply.put(outcome)
        finally:
            if self._executor is not None:
                self._executor.close()

    def run(self, job: Job, task: Task) -> Outcome:
        reply: queue.SimpleQueue = queue.SimpleQueue()
        self._requests.put((job, task, reply))
        return reply.get()

    def close(self) -> None:
        ex = self._executor
        if ex is not None and self._busy:
            ex.stop_renders()  # a task the client cancelled is still rendering: stop it
        self._requests.put(None)
        self._thread.join(timeout=15)


def _host(session: str) -> _RenderHost:
    key = (session, threading.get_ident())
    with _HOSTS_LOCK:
        host = _HOSTS.get(key)
        if host is None:
            host = _HOSTS[key] = _RenderHost()
        return host


def _worker_address() -> str | None:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return None


def _render_task(session: str, job: Job, task: Task, marker: str | None) -> Outcome:
    """One run on a Dask worker: check the study folder, render through this thread's render host."""
    where = f"the Dask worker {_worker_address()} on {socket.gethostname()}"
    if task.out is not None:
        folder = os.path.dirname(task.out)
        if not os.path.isdir(folder) or (marker is not None and not os.path.exists(marker)):
            return Outcome(task, False, host=socket.gethostname(), worker=_worker_address(), unreachable=True,
                           error=f"{where} cannot see the study folder {folder} (it is not on a file system "
                                 "this worker shares)")
    outcome = _host(session).run(job, task)
    outcome.host = socket.gethostname()
    outcome.worker = _worker_address()
    return outcome


def _end_session(session: str) -> int:
    """Stop this worker's render hosts of ``session`` (their render processes exit)."""
    with _HOSTS_LOCK:
        hosts = [_HOSTS.pop(k) for k in [k for k in _HOSTS if k[0] == session]]
    for h in hosts:
        h.close()
    return len(hosts)


def _check_folder(folder: str, token: str) -> str | None:
    """What keeps this worker from writing the study's runs into ``folder`` (None: nothing)."""
    where = f"{socket.gethostname()} ({_worker_address()})"
    if not os.path.isdir(folder):
        return f"{where}: the folder does not exist there"
    if not os.path.isfile(os.path.join(folder, token)):
        return f"{where}: the folder exists but is another one (the file the client just wrote is not in it)"
    try:
        fd, path = tempfile.mkstemp(prefix=".lterror-probe-", dir=folder)
        os.close(fd)
        os.unlink(path)
    except OSError as exc:
        return f"{where}: cannot write in it ({exc.strerror})"
    return None


# ---------------------------------------------------------------------------------------------
# client side


class DaskExecutor(Executor):
    """Runs tasks on the workers of a :class:`distributed.Client`.

    ``n_workers`` is the cluster's number of worker threads (one render at a time each; give
    workers one thread and one core each, see docs/cluster.md), counted when the executor starts
    and again at each :meth:`broadcast`.

    Parameters
    ----------
    client : distributed.Client
        A connected client; it is not closed here.
    wait : float, optional
        Seconds to wait for a first worker (a batch scheduler may start them late).
    """

    def __init__(self, client, *, wait: float = WORKER_WAIT):
        self.client = client
        self._session = uuid.uuid4().hex
        self._jobs: dict[str, Job] = {}
        self._pending: dict[str, tuple[Any, Task]] = {}
        self._stream = None
        self._marker: str | None = None
        self._names = itertools.count()
        try:
            client.wait_for_workers(1, timeout=wait)
        except (TimeoutError, OSError) as exc:
            raise ClusterError(f"no Dask worker joined the cluster at {client.scheduler.address} within {wait:g} s "
                               f"({exc}); start workers (docs/cluster.md) and run the command again") from None
        self.n_workers = self._slots()

    def _slots(self) -> int:
        return max(1, sum(self.client.nthreads().values()))

    def check_folder(self, folder: Path) -> None:
        folder = Path(folder)
        token = f".lterror-shared-{self._session}"
        (folder / token).write_text(socket.gethostname())
        try:
            answers = self.client.run(_check_folder, str(folder), token)
        finally:
            (folder / token).unlink(missing_ok=True)
        bad = sorted(p for p in answers.values() if p)
        if bad:
            raise StudyError(f"{folder}: not every Dask worker can write the study folder; " + "; ".join(bad)
                             + ". Every worker writes its runs there itself: put the study folder on a file system "
                               "all nodes share, at the same path (docs/cluster.md)")
        lock = folder / ".lterror.lock"
        self._marker = str(lock) if lock.exists() else None

    def register(self, job: Job) -> None:
        self._jobs[job.key] = job

    def _submit(self, task: Task, **where):
        if task.job not in self._jobs:
            raise KeyError(f"job {task.job!r} is not registered")
        key = f"lterror-{task.job}-seed{task.seed}-{self._session[:8]}-{next(self._names)}"
        return self.client.submit(_render_task, self._session, self._jobs[task.job], task, self._marker,
                                  key=key, pure=False, **where)

    def submit(self, task: Task) -> None:
        future = self._submit(task)
        self._pending[future.key] = (future, task)
        if self._stream is not None:
            self._stream.add(future)

    def _outcome(self, future, task: Task) -> Outcome:
        try:
            return future.result()
        except Exception as exc:  # the task's workers died too often (KilledWorker), or it was cancelled
            return Outcome(task, False, error=f"the Dask task failed: {type(exc).__name__}: {exc}")

    def as_completed(self) -> Iterator[Outcome]:
        from distributed import as_completed

        self._stream = as_completed([f for f, _ in self._pending.values()])
        try:
            for future in self._stream:
                _, task = self._pending.pop(future.key)
                outcome = self._outcome(future, task)
                future.release()
                yield outcome
        finally:
            self._stream = None

    def broadcast(self, task: Task) -> list[Outcome]:
        if self._pending:
            raise RuntimeError("broadcast needs idle workers; drain as_completed() first")
        # one task per worker thread, each pinned to its worker; a worker lost meanwhile hands its
        # task to another (allow_other_workers), so a calibration never waits for a dead worker
        futures = [self._submit(task, workers=[address], allow_other_workers=True)
                   for address, threads in self.client.nthreads().items() for _ in range(threads)]
        self.n_workers = len(futures)
        return [self._outcome(f, task) for f in futures]

    def close(self) -> None:
        futures = [f for f, _ in self._pending.values()]
        self._pending.clear()
        with contextlib.suppress(Exception):
            if futures:
                self.client.cancel(futures)
            self.client.run(_end_session, self._session)


# ---------------------------------------------------------------------------------------------
# connecting


def parse_dask(spec: str) -> tuple[str, int | str]:
    """``"local:K"`` -> ``("local", K)``; anything else is a scheduler address -> ``("address", spec)``."""
    from lterror.errors import InputError

    spec = str(spec).strip()
    if spec.startswith("local:") or spec == "local":
        _, _, k = spec.partition(":")
        if not k.isdigit() or int(k) < 1:
            raise InputError(f"--dask {spec}: give local:K with K >= 1 worker processes (e.g. local:2), or a "
                             "scheduler address such as tcp://host:8786")
        return "local", int(k)
    if "://" not in spec and ":" not in spec:
        raise InputError(f"--dask {spec}: not local:K nor a scheduler address (tcp://host:8786)")
    return "address", spec


@contextlib.contextmanager
def dask_client(spec: str | None = None, *, scheduler_file: str | os.PathLike | None = None,
                timeout: float = 30.0) -> Iterator[Any]:
    """A :class:`distributed.Client` for the command line's options, closed on exit.

    ``local:K`` starts a :class:`distributed.LocalCluster` of K worker processes with one thread
    each (one render at a time per process, as the local executor); an address (``tcp://host:port``)
    or ``scheduler_file`` connects to a running scheduler (``dask scheduler``, dask-jobqueue).
    """
    from distributed import Client, LocalCluster

    if (spec is None) == (scheduler_file is None):
        from lterror.errors import InputError

        raise InputError("give either --dask or --dask-scheduler-file")
    cluster = None
    try:
        if scheduler_file is not None:
            if not Path(scheduler_file).is_file():
                raise ClusterError(f"{scheduler_file}: no such scheduler file; start the scheduler with "
                                   "`dask scheduler --scheduler-file FILE` (docs/cluster.md)")
            client = Client(scheduler_file=str(scheduler_file), timeout=timeout)
        else:
            kind, value = parse_dask(spec)
            if kind == "local":
                cluster = LocalCluster(n_workers=value, threads_per_worker=1, processes=True,
                                       dashboard_address="127.0.0.1:0")
                client = Client(cluster)
            else:
                client = Client(value, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        if cluster is not None:
            cluster.close()
        where = scheduler_file if scheduler_file is not None else spec
        raise ClusterError(f"{where}: cannot reach the Dask scheduler ({exc}); check the address, or start one "
                           "with `dask scheduler` (docs/cluster.md)") from None
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
