"""A process that saves figures for :class:`lterror.report._style.FigureSaver`.

The worker (:func:`main`, started by :meth:`Worker.start`) imports the figure modules, says it is
ready, then saves each figure it is sent (pickled, with the path and the suffixes
:func:`~lterror.report._style.save_formats` takes) and answers with the job's error (or ``None``)
and the warnings it gave, until its input ends. Messages both ways are pickles, each after its
length (8 bytes, little-endian), on the worker's stdin and on the stdout it had when it started;
whatever the figure code prints goes to stderr. :class:`Worker` is the parent's side.
"""

from __future__ import annotations

import os
import pickle
import signal
import site
import struct
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

_LENGTH = struct.Struct("<Q")
READY = "ready"


def _frame(message: Any) -> bytes:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    return _LENGTH.pack(len(data)) + data


class Worker:
    """The parent's side of one worker process: :meth:`send` a job, :meth:`messages` to read
    what it answered. (Its state, ready or saving which job, is :class:`FigureSaver`'s.)"""

    def __init__(self, proc: subprocess.Popen):
        self.proc = proc
        self._buffer = bytearray()

    @classmethod
    def start(cls) -> "Worker | None":
        """A new worker, or None where none can start (no ``select`` on pipes: Windows; no
        interpreter to start)."""
        if sys.platform == "win32" or not sys.executable:
            return None
        env = dict(os.environ)
        # the lterror this process runs, also where it is not installed (a source tree on
        # sys.path); an installed one is found as it is (a site directory put first on the path
        # would come before the standard library)
        here = Path(__file__).resolve().parents[2]
        site_dirs = {Path(p).resolve() for p in [*site.getsitepackages(), site.getusersitepackages()]}
        if here not in site_dirs:
            env["PYTHONPATH"] = os.pathsep.join([str(here), *filter(None, [env.get("PYTHONPATH")])])
        try:
            # -c, not -m: the package imports this module, and runpy warns when it is run again
            proc = subprocess.Popen([sys.executable, "-c", "from lterror.report._worker import main; main()"],
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, close_fds=True)
        except OSError:
            return None
        return cls(proc)

    def fileno(self) -> int:
        """What to ``select`` on for its answers."""
        return self.proc.stdout.fileno()

    def messages(self) -> list | None:
        """The whole messages that arrived (read once, without waiting if :meth:`fileno` is
        readable); None once the worker's output has ended."""
        chunk = os.read(self.fileno(), 1 << 20)
        if not chunk:
            return None
        self._buffer += chunk
        out = []
        while len(self._buffer) >= _LENGTH.size:
            (size,) = _LENGTH.unpack_from(self._buffer)
            if len(self._buffer) < _LENGTH.size + size:
                break
            out.append(pickle.loads(bytes(self._buffer[_LENGTH.size:_LENGTH.size + size])))
            del self._buffer[:_LENGTH.size + size]
        return out

    def send(self, job: tuple) -> bool:
        """Give the worker ``job`` = (pickled figure, base path, suffixes); False if it has ended."""
        try:
            self.proc.stdin.write(_frame(job))
            self.proc.stdin.flush()
        except (OSError, ValueError):  # a broken pipe, or the input closed already
            return False
        return True

    def close_input(self) -> None:
        """No more jobs: the worker exits once it has answered the last one."""
        try:
            self.proc.stdin.close()
        except OSError:
            pass

    def stop(self, *, wait: float) -> None:
        """End the worker: its input closed, which it answers by exiting; killed if it has not
        within ``wait`` seconds."""
        self.close_input()
        try:
            self.proc.wait(timeout=wait)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        try:
            self.proc.stdout.close()
        except OSError:
            pass


def _receive(stream) -> Any:
    head = stream.read(_LENGTH.size)
    if len(head) < _LENGTH.size:
        return None
    (size,) = _LENGTH.unpack(head)
    return pickle.loads(stream.read(size))


def main() -> None:
    # the parent ends the workers (closing their input) on Ctrl-C; the terminal's SIGINT reaches
    # this process too, which would die with a traceback in the middle of a file
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # ended mid-figure (the report failed): unwind, so that the figure's temporary file is removed
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))
    messages = os.fdopen(os.dup(1), "wb")  # buffered: each answer written whole, then flushed
    os.dup2(2, 1)
    jobs = sys.stdin.buffer
    import lterror.report.html  # noqa: F401 - every figure module, for the pickles' classes
    from lterror.report._style import save_formats

    messages.write(_frame(READY))
    messages.flush()
    while (job := _receive(jobs)) is not None:
        blob, base, suffixes = job
        error = None
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                save_formats(pickle.loads(blob), base, suffixes)
            except Exception as exc:  # noqa: BLE001 - the parent raises it
                error = exc
                try:
                    pickle.dumps(error)
                except Exception:  # noqa: BLE001 - an error that does not pickle goes as its text
                    error = RuntimeError(f"{type(exc).__name__}: {exc}")
        # the warnings go to the parent, which gives them as its own (the CLI prints them its way)
        found = [(w.category if isinstance(w.category, type) and issubclass(w.category, Warning) else UserWarning,
                  str(w.message)) for w in caught]
        messages.write(_frame((error, found)))
        messages.flush()
    sys.stderr.flush()
    os._exit(0)  # nothing to tear down: every file is written and closed

