"""Renders on this machine: persistent worker processes behind the :class:`~lterror.executors.base.Executor`
interface.

:class:`LocalExecutor` runs K processes on this machine. Each keeps the backends it loaded (the
scene is loaded once per job via ``prepare``, then one untimed ``warmup``, and one more untimed
render at each budget it has not rendered yet, since JIT renderers compile per budget), renders many seeds
and writes each EXR itself (atomically, with :func:`lterror.io.write_exr`); only small metadata goes
back to the parent. The Dask executor (:mod:`lterror.executors.dask`) runs one of these, with one
worker process, inside every Dask worker: the same caching, crash and timeout handling.

Workers are started with the ``spawn`` method (renderers start thread pools and JIT compilers that
do not survive ``fork``), ignore Ctrl-C (the parent stops them), and die with the parent even when
it is killed with SIGKILL (Linux ``PR_SET_PDEATHSIG``; elsewhere they exit when their pipe closes).
A worker that dies mid-render (a renderer crash) yields a failed :class:`Outcome` and is replaced.
So does one whose render outlasts the algorithm's ``timeout`` (seconds; any renderer): the worker
says when each render starts, and the parent stops it at ``timeout`` plus :func:`timeout_grace`
after that (in-process renderers cannot be interrupted from inside; killing the process is the one
way that always works).

Stopping a worker
    A worker is stopped with SIGTERM (then SIGKILL after :data:`STOP_GRACE` seconds); its parent's
    death also sends it SIGTERM. A worker is born with SIGTERM and SIGHUP blocked (the parent blocks
    them while it starts the process, and a signal mask survives exec), so every thread in it
    (numpy's and the renderers' too) blocks them, and one thread waits for them in ``sigwait``: it
    kills what the loaded backends run outside the process (a command renderer's process group,
    :meth:`RenderBackend.abort`), removes their temporary files and exits, also while the main
    thread is inside a renderer.
"""

from __future__ import annotations

import collections
import contextlib
import errno
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
import traceback
from multiprocessing.connection import wait
from typing import Any, Iterator

from lterror.executors.base import Executor, Job, Outcome, Task, timeout_grace

__all__ = ["LocalExecutor", "set_parent_death_signal"]

#: seconds a worker gets to stop its renderer and exit after SIGTERM before it is killed
STOP_GRACE = 2.0
#: what a worker stopped by SIGTERM or SIGHUP exits with (128 + SIGTERM, as a shell reports it)
_STOPPED = 128 + signal.SIGTERM
_STOP_SIGNALS = {signal.SIGTERM, signal.SIGHUP}


# ---------------------------------------------------------------------------------------------
# worker side


def _find_prctl():
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


# resolved at import: a forked child (a command renderer before exec) must not load libraries
_PRCTL = _find_prctl()


def set_parent_death_signal(sig: int) -> None:
    """Have Linux send ``sig`` to this process when the thread that started it exits
    (``PR_SET_PDEATHSIG``; nothing elsewhere). Safe between fork and exec."""
    if _PRCTL is not None:
        _PRCTL(1, int(sig), 0, 0, 0)


def _disk_full(exc: BaseException) -> bool:
    """Whether writing failed because the disk is full (OpenEXR says so only in its message)."""
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    text = str(exc)
    return os.strerror(errno.ENOSPC) in text or os.strerror(errno.EDQUOT) in text


def _format_error(exc: BaseException) -> str:
    from lterror.errors import LterrorError

    msg = f"{type(exc).__name__}: {exc}"
    if not isinstance(exc, LterrorError):  # an unexpected exception: keep where it came from
        tb = traceback.format_exception(type(exc), exc, exc.__traceback__)
        msg += "\n" + "".join(tb[-3:])[-1500:]
    return msg


class _WorkerState:
    """The backends one worker process has loaded, least recently used first."""

    def __init__(self, cache_size: int = 2):
        self.jobs: dict[str, Job] = {}
        self.loaded: collections.OrderedDict[str, Any] = collections.OrderedDict()
        self.versions: dict[str, str] = {}
        self.warm: dict[str, set[int]] = {}
        self.cache_size = cache_size
        self.loading: Any = None  # the backend being prepared (not yet in ``loaded``)

    def backend(self, key: str):
        if key in self.loaded:
            self.loaded.move_to_end(key)
            return self.loaded[key]
        from lterror.render import get_backend

        job = self.jobs[key]
        cls = get_backend(job.renderer)
        while len(self.loaded) >= self.cache_size:
            _, old = self.loaded.popitem(last=False)
            old.close()
        backend = self.loading = cls()
        try:
            scene = job.scene.load(resolution=job.resolution) if hasattr(job.scene, "load") else job.scene
            backend.prepare(scene, dict(job.algorithm), resolution=job.resolution, threads=job.threads)
            backend.warmup()
            self.versions[key] = cls.version()
        except BaseException:
            backend.close()
            raise
        finally:
            self.loading = None
        self.warm[key] = set()
        self.loaded[key] = backend
        return backend

    def run(self, task: Task, worker: int, starting=lambda: None) -> Outcome:
        """Render ``task``; ``starting()`` is called before each render (the parent's timeout clock)."""
        try:
            backend = self.backend(task.job)
        except Exception as exc:
            return Outcome(task, False, error=f"loading the scene failed: {_format_error(exc)}",
                           worker=worker)
        try:
            if backend.warm_per_budget and self.jobs[task.job].timed and task.spp not in self.warm[task.job]:
                starting()
                backend.render(seed=task.seed, spp=task.spp)
                self.warm[task.job].add(task.spp)
            starting()
            res = backend.render(seed=task.seed, spp=task.spp)
        except Exception as exc:
            return Outcome(task, False, error=_format_error(exc), worker=worker,
                           version=self.versions.get(task.job))
        if task.out is not None:
            from lterror.io import write_exr

            try:
                write_exr(task.out, res.image, compression="none")  # noise does not compress
            except Exception as exc:
                return Outcome(task, False, error=f"writing the image failed: {_format_error(exc)}",
                               worker=worker, version=self.versions.get(task.job), disk_full=_disk_full(exc))
        return Outcome(task, True, seconds=float(res.seconds), cpu_seconds=float(res.cpu_seconds),
                       threads=int(res.threads), spp=int(res.spp), version=self.versions[task.job],
                       extra=dict(res.extra), worker=worker)

    def close(self) -> None:
        for b in self.loaded.values():
            try:
                b.close()
            except Exception:
                pass
        self.loaded.clear()

    def abort(self) -> None:
        """Kill what the backends run outside this process and remove their files (another thread)."""
        for b in [self.loading, *list(self.loaded.values())]:
            if b is not None:
                try:
                    b.abort()
                except Exception:
                    pass


def _stop_on_signal(state: _WorkerState) -> None:
    from lterror.io.atomic import remove_open_partials

    signal.sigwait(_STOP_SIGNALS)
    state.abort()
    remove_open_partials()  # a run being written when the parent died leaves no partial file behind
    os._exit(_STOPPED)


def _worker_main(conn, worker: int) -> None:
    # SIGTERM and SIGHUP are blocked in every thread since the process began (_Worker): they reach
    # only the stopper thread, which works while the main thread renders
    set_parent_death_signal(signal.SIGTERM)
    parent = mp.parent_process()
    if parent is not None and os.getppid() != parent.pid:
        return  # the parent died before the line above
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    state = _WorkerState()
    threading.Thread(target=_stop_on_signal, args=(state,), name="lterror-stop", daemon=True).start()
    try:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                return  # the parent is gone
            kind = msg[0]
            if kind == "job":
                state.jobs[msg[1].key] = msg[1]
            elif kind == "task":
                conn.send(state.run(msg[1], worker, starting=lambda: conn.send(("render",))))
            elif kind == "stop":
                return
    finally:
        state.close()


# ---------------------------------------------------------------------------------------------
# parent side


class _Worker:
    def __init__(self, ctx, index: int):
        self.index = index
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_worker_main, args=(child, index), daemon=True,
                                name=f"lterror-worker-{index}")
        # the child inherits this thread's signal mask: it is born with the stop signals blocked,
        # before the imports of its bootstrap start threads (numpy's) that would otherwise take them.
        # Starting multiprocessing's resource tracker unblocks SIGTERM here: start it first
        from multiprocessing import resource_tracker

        resource_tracker.ensure_running()
        old = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
        try:
            self.proc.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
        child.close()
        self.jobs: set[str] = set()
        self.task: Task | None = None
        self.deadline: float | None = None  # monotonic time at which the current render is stopped


class LocalExecutor(Executor):
    """K persistent worker processes on this machine.

    Parameters
    ----------
    workers : int
        Number of processes (see :func:`default_workers`).
    """

    def __init__(self, workers: int):
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.n_workers = int(workers)
        self._ctx = mp.get_context("spawn")
        self._jobs: dict[str, Job] = {}
        self._queue: collections.deque[Task] = collections.deque()
        self._workers = [_Worker(self._ctx, i) for i in range(self.n_workers)]
        self._closed = False

    def register(self, job: Job) -> None:
        self._jobs[job.key] = job

    def submit(self, task: Task) -> None:
        if task.job not in self._jobs:
            raise KeyError(f"job {task.job!r} is not registered")
        self._queue.append(task)

    def _send(self, w: _Worker, task: Task) -> None:
        if task.job not in w.jobs:
            w.conn.send(("job", self._jobs[task.job]))
            w.jobs.add(task.job)
        w.conn.send(("task", task))
        w.task = task
        w.deadline = None

    def _replace(self, w: _Worker) -> None:
        try:
            w.conn.close()
        except OSError:
            pass
        self._workers[w.index] = _Worker(self._ctx, w.index)

    def _timeout(self, task: Task) -> float | None:
        t = self._jobs[task.job].algorithm.get("timeout")
        return None if t is None else float(t)

    def _collect(self) -> list[Outcome]:
        """Wait for at least one busy worker to answer, die or time out; return what came back."""
        busy = [w for w in self._workers if w.task is not None]
        if not busy:
            return []
        waitables: dict[Any, _Worker] = {}
        for w in busy:
            waitables[w.conn] = w
            waitables[w.proc.sentinel] = w
        deadlines = [w.deadline for w in busy if w.deadline is not None]
        wait_for = None if not deadlines else max(0.0, min(deadlines) - time.monotonic())
        out = []
        for ready in wait(list(waitables), wait_for):
            w = waitables[ready]
            if w.task is None:
                continue  # already handled through its other handle
            task = w.task
            try:
                if ready is w.conn or w.conn.poll():
                    msg = w.conn.recv()
                    if isinstance(msg, tuple) and msg[:1] == ("render",):
                        limit = self._timeout(task)
                        if limit is not None:
                            w.deadline = time.monotonic() + limit + timeout_grace(limit)
                        continue
                    out.append(msg)
                    w.task = None
                    continue
            except (EOFError, OSError):
                pass
            w.proc.join(timeout=5)
            code = w.proc.exitcode
            how = (f"signal {-code}" if code is not None and code < 0 else
                   "stopped by SIGTERM" if code == _STOPPED else f"exit code {code}")
            out.append(Outcome(task, False, error=f"the worker process died while rendering ({how}); the "
                               "renderer crashed or ran out of memory", worker=w.index))
            w.task = None
            self._replace(w)
        now = time.monotonic()
        for w in busy:
            if w.task is not None and w.deadline is not None and now >= w.deadline:
                limit = self._timeout(w.task)
                out.append(Outcome(w.task, False, worker=w.index, error=(
                    f"the render took longer than timeout = {limit:g} s (seed {w.task.seed}, spp {w.task.spp}); "
                    "its worker process was stopped. Raise timeout, lower the budget (spp or "
                    "target_seconds), or check the renderer for a hang")))
                w.task = None
                _stop(w)
                self._replace(w)
        return out

    def _dispatch(self) -> None:
        for w in self._workers:
            if w.task is None and self._queue:
                self._send(w, self._queue.popleft())

    def as_completed(self) -> Iterator[Outcome]:
        while True:
            self._dispatch()
            if all(w.task is None for w in self._workers) and not self._queue:
                return
            outcomes = self._collect()
            # hand the freed workers their next task before the caller records these outcomes
            # (a manifest commit), so that no worker waits for the main process
            self._dispatch()
            yield from outcomes

    def broadcast(self, task: Task) -> list[Outcome]:
        if any(w.task is not None for w in self._workers):
            raise RuntimeError("broadcast needs idle workers; drain as_completed() first")
        for w in self._workers:
            self._send(w, task)
        outcomes: list[Outcome] = []
        while any(w.task is not None for w in self._workers):
            outcomes += self._collect()
        return outcomes

    def stop_renders(self) -> None:
        """SIGTERM every worker that is rendering (safe from another thread: :meth:`as_completed`
        then reports their tasks failed and replaces them)."""
        for w in list(self._workers):
            if w.task is not None:
                with contextlib.suppress(OSError, AttributeError):
                    w.proc.terminate()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for w in self._workers:
            if w.task is not None:  # rendering (an exception or Ctrl-C in the caller): stop it now
                w.proc.terminate()
                continue
            try:
                w.conn.send(("stop",))
            except OSError:
                pass
        now = time.monotonic()
        deadlines = {w.index: now + (STOP_GRACE if w.task is not None else 10) for w in self._workers}
        for w in self._workers:
            w.proc.join(timeout=max(0.1, deadlines[w.index] - time.monotonic()))
            if w.proc.is_alive():
                _stop(w)
            w.conn.close()


def _stop(w: _Worker) -> None:
    """SIGTERM (the worker kills its renderer's processes), SIGKILL if it has not exited soon."""
    w.proc.terminate()
    w.proc.join(timeout=STOP_GRACE)
    if w.proc.is_alive():
        w.proc.kill()
        w.proc.join(timeout=5)
