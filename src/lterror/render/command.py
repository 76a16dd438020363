"""Any renderer with a command line: an argument-list template run once per seed.

An ``[[algorithm]]`` table with ``renderer = "command"`` gives ``command``, a list of strings in
which these placeholders are replaced (``{{`` and ``}}`` give literal braces)::

    {scene}   the scene file (the [[scene]] table's `file`)
    {seed}    the run's seed            {spp}     the run's samples per pixel
    {out}     the image the renderer must write (EXR, or PFM with output = "pfm")
    {threads} threads per run           {width} {height}  the study's resolution

The list is run as it is (``subprocess`` with an argument list, never a shell, so no quoting
problems and no injection). The wall time of the process is the run's ``seconds`` (it includes
the renderer's start-up and scene loading: a command-line renderer cannot separate them), its
CPU time is the child's user + system time. A non-zero exit, a timeout, or a missing or unreadable
output is a :class:`~lterror.errors.RenderError` carrying the tail of the renderer's stderr, which
the runner records as a failed run.

Optional keys: ``output`` (``"exr"``, default, or ``"pfm"``), ``timeout`` (seconds per run),
``env`` (a table of extra environment variables), ``cwd`` (working directory, an existing folder;
default the scene file's folder). Templates for pbrt-v4 and Mitsuba 0.6 are in ``docs/generation.md``.

Processes
    The renderer runs in a session and process group of its own, which is killed (SIGKILL) when
    the render ends, on a timeout, or when the worker is stopped (:meth:`CommandBackend.abort`), so
    no process a renderer started (a shell script's children) outlives its run. It also gets Linux'
    ``PR_SET_PDEATHSIG`` = SIGKILL: it dies when its worker does, however the worker dies. Its
    output goes to a file, not a pipe, so a leftover child holding the pipe cannot stall a run.
    Temporary folders are ``$TMPDIR/lterror-cmd-<worker pid>-*``; a later start removes those of
    dead workers (never one whose owner is alive).

libLLVM
    Mitsuba 3's own ``mitsuba`` command picks a libLLVM by itself and, on a machine whose first
    match is Debian 12's libLLVM 15, aborts at the first render (``LLVM ERROR: Cannot select ...
    fminimum``). So every command's environment gets ``DRJIT_LIBLLVM_PATH`` set to the library
    :func:`lterror.render.llvm.configure_llvm` chose for the in-process backend (libLLVM >= 17),
    unless the study's ``env`` sets it or none was found; the variable means nothing to other
    renderers. The value used is recorded in each run's ``extra``.
"""

from __future__ import annotations

import contextlib
import os
import re
import resource
import select
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from lterror.errors import RenderError
from lterror.io.atomic import pid_alive
from lterror.render.base import SAMPLER_KINDS, Option, OptionError, RenderBackend, RenderResult

__all__ = ["CommandBackend", "PLACEHOLDERS", "expand"]

PLACEHOLDERS = ("scene", "seed", "spp", "out", "threads", "width", "height")
_FIELD = re.compile(r"\{\{|\}\}|\{([^{}]*)\}")
_STDERR_TAIL = 2000
#: the most of a renderer's output read back for messages
_LOG_READ = 1 << 20
_TEMP_PREFIX = "lterror-cmd-"
_TEMP_NAME = re.compile(r"lterror-cmd-(\d+)-[A-Za-z0-9_]+")


def expand(template: str, values: dict[str, Any]) -> str:
    """Replace ``{name}`` placeholders in one argument; ``{{``/``}}`` are literal braces.

    Raises KeyError for a placeholder that is not in ``values``.
    """

    def sub(m: re.Match) -> str:
        tok = m.group(0)
        if tok == "{{":
            return "{"
        if tok == "}}":
            return "}"
        return str(values[m.group(1)])

    return _FIELD.sub(sub, template)


def _fields(arg: str) -> list[str]:
    return [m.group(1) for m in _FIELD.finditer(arg) if m.group(1) is not None]


class CommandBackend(RenderBackend):
    """Run a command-line renderer once per run (see the module docstring)."""

    name = "command"
    # timeout, integrator, sampler: keys of every algorithm (the last two only label a command's runs)
    options = (
        Option("command", "strings", None, "the argument list, with placeholders "
               + ", ".join("{" + p + "}" for p in PLACEHOLDERS), default_doc="required"),
        Option("output", "choice", "exr", "the image format the renderer writes at {out}", choices=("exr", "pfm")),
        Option("env", "table", None, "extra environment variables", default_doc="none"),
        Option("cwd", "string", None, "working directory (an existing folder)", default_doc="the scene file's folder"),
        Option("sampler_kind", "choice", None, "what the renderer's samples are, for the report's per-second "
               "notes", choices=SAMPLER_KINDS, default_doc="unknown"),
        Option("consistent_biased", "boolean", None, "whether the renderer's estimator is biased but consistent "
               "(photon mapping, vertex merging), for the report's per-second notes", default_doc="unknown"),
    )
    requires_scene_file = True
    #: every run is a new process: an untimed render per new budget (see executors) warms nothing
    warm_per_budget = False

    @classmethod
    def validate(cls, algorithm: dict[str, Any], *, threads: int = 1) -> None:
        cmd = algorithm.get("command")
        if cmd is None:
            raise OptionError("command", 'command is missing; give the renderer\'s argument list, e.g. command = '
                             '["pbrt", "--seed", "{seed}", "--spp", "{spp}", "--outfile", "{out}", "{scene}"]')
        if not isinstance(cmd, list) or not cmd or not all(isinstance(a, str) for a in cmd):
            raise OptionError("command", f"command = {cmd!r} must be a non-empty list of strings (one per argument; it "
                             "is not run through a shell)")
        used = set()
        for arg in cmd:
            for f in _fields(arg):
                if f not in PLACEHOLDERS:
                    raise OptionError("command", f"command: unknown placeholder {{{f}}} in {arg!r}; allowed values: "
                                     + ", ".join("{" + p + "}" for p in PLACEHOLDERS)
                                     + " (write {{ and }} for literal braces)")
                used.add(f)
        for needed in ("out", "seed"):
            if needed not in used:
                raise OptionError("command", f"command must contain {{{needed}}}: "
                                 + ("the renderer has to write the image where lterror reads it"
                                    if needed == "out" else
                                    "every run needs its own seed, or all runs are the same image"))
        if "spp" not in used:
            raise OptionError("command", "command must contain {spp}: the run's budget has to reach the renderer")
        program = expand(cmd[0], {p: "" for p in PLACEHOLDERS})
        if shutil.which(program) is None:
            if not Path(program).is_file():
                raise OptionError("command", f"command[0] = {cmd[0]!r} is not an executable on PATH; give its full path")
            if not os.access(program, os.X_OK):
                raise OptionError("command", f"command[0] = {cmd[0]!r} is not executable; make it so (chmod +x) or run it "
                                 "through its interpreter, e.g. command = [\"bash\", \"render.sh\", ...]")
        cls.check_options(algorithm, ("output", "sampler_kind", "consistent_biased"))
        env = algorithm.get("env", {})
        if not cls.option("env").accepts(env):
            raise OptionError("env", f"env = {env!r} must be a table of strings")
        cwd = algorithm.get("cwd")
        if cwd is not None:
            if not cls.option("cwd").accepts(cwd):
                raise OptionError("cwd", f"cwd = {cwd!r} must be the path of a folder (a string)")
            if not Path(cwd).expanduser().is_dir():
                raise OptionError("cwd", f"cwd = {cwd!r} is not an existing folder ({Path(cwd).expanduser().absolute()}); "
                                 "create it or fix the path (relative paths start where lterror runs)")

    @classmethod
    def facts(cls, algorithm: dict[str, Any]) -> dict[str, Any]:
        """The table's own ``integrator``/``sampler`` labels, and ``sampler_kind`` and
        ``consistent_biased`` as the table declares them (``None``: unknown; lterror cannot tell
        what a command renders)."""
        return {"integrator": algorithm.get("integrator"), "sampler": algorithm.get("sampler"),
                "sampler_kind": algorithm.get("sampler_kind"), "consistent_biased": algorithm.get("consistent_biased")}

    @classmethod
    def uses_resolution(cls, algorithm: dict[str, Any]) -> str | None:
        cmd = algorithm.get("command") or []
        # the template's own parser: "{{width}}" is literal
        used = any(isinstance(a, str) and {"width", "height"} & set(_fields(a)) for a in cmd)
        return "command" if used else None

    @classmethod
    def version(cls) -> str:
        return "command"

    def prepare(self, scene: Any, algorithm: dict[str, Any], *, resolution: tuple[int, int] | None,
                threads: int) -> None:
        if not isinstance(scene, (str, os.PathLike)):
            raise RenderError("the command renderer needs a scene file ([[scene]] file = ...), not a "
                              "built-in scene")
        self.validate(algorithm)
        self.algorithm = dict(algorithm)
        self.scene = Path(scene)
        self.template = list(algorithm["command"])
        self.output = algorithm.get("output", "exr")
        self.timeout = algorithm.get("timeout")
        self.env = {**os.environ, **algorithm.get("env", {})}
        if "DRJIT_LIBLLVM_PATH" not in algorithm.get("env", {}):
            llvm = _usable_llvm()
            if llvm is not None:
                self.env["DRJIT_LIBLLVM_PATH"] = llvm
        self.cwd = Path(algorithm["cwd"]).expanduser() if algorithm.get("cwd") else self.scene.parent
        self.resolution = resolution
        self.threads = int(threads)
        self.program = shutil.which(self.template[0]) or self.template[0]
        self._proc: subprocess.Popen | None = None
        _remove_dead_temp_folders()
        self._tmp = tempfile.TemporaryDirectory(prefix=f"{_TEMP_PREFIX}{os.getpid()}-", ignore_cleanup_errors=True)

    def warmup(self) -> None:
        """Nothing to warm up: every run is a fresh process (file caches warm on the first run)."""

    def argv(self, *, seed: int, spp: int, out: Path) -> list[str]:
        w, h = self.resolution if self.resolution is not None else ("", "")
        values = {"scene": self.scene, "seed": seed, "spp": spp, "out": out, "threads": self.threads,
                  "width": w, "height": h}
        return [expand(a, values) for a in self.template]

    def _run(self, argv: list[str], log: Path) -> tuple[int | None, float, float]:
        """Run ``argv`` in its own process group with its output in ``log``; its exit status (None
        after a timeout), wall seconds and CPU seconds. The group is killed before returning."""
        from lterror.executors import set_parent_death_signal

        worker = os.getpid()

        def child_setup() -> None:  # in the renderer's process, before exec
            signal.pthread_sigmask(signal.SIG_SETMASK, set())  # the worker's blocked SIGTERM survives exec
            set_parent_death_signal(signal.SIGKILL)
            if os.getppid() != worker:  # the worker died before the line above
                os._exit(1)

        if not self.cwd.is_dir():
            raise RenderError(f"cwd = {str(self.cwd)!r}: no such folder; create it or fix cwd in the study")
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        with open(log, "wb") as fh:
            t0 = time.perf_counter()
            try:
                proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT,
                                        cwd=self.cwd, env=self.env, start_new_session=True,
                                        preexec_fn=child_setup)
            except FileNotFoundError:
                raise RenderError(f"cannot run {argv[0]!r}: no such program; give the full path in command[0]") from None
            except PermissionError:
                raise RenderError(f"cannot run {argv[0]!r}: permission denied; make it executable (chmod +x) "
                                  "or run it through its interpreter") from None
            self._proc = proc
            try:
                exited = _wait_for_exit(proc, self.timeout)
                seconds = time.perf_counter() - t0
            finally:
                _kill_group(proc.pid)  # its leftovers (and itself, after a timeout): nothing outlives the run
                proc.wait()
                self._proc = None
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        return (proc.returncode if exited else None), seconds, cpu

    def render(self, *, seed: int, spp: int) -> RenderResult:
        if self._tmp is None:
            raise RenderError("the command backend is closed")
        out = Path(self._tmp.name) / f"run_seed{seed}.{self.output}"
        log = Path(self._tmp.name) / "output.log"
        argv = self.argv(seed=seed, spp=spp, out=out)
        try:
            code, seconds, cpu = self._run(argv, log)
            text = _read_log(log)
            if code is None:
                raise RenderError(f"{argv[0]} took longer than timeout = {self.timeout} s (seed {seed}, spp {spp})"
                                  + _tail(text))
            if code != 0:
                raise RenderError(f"{argv[0]} exited with status {code} (seed {seed}, spp {spp})"
                                  + _llvm_hint(text, None, self.env) + _tail(text))
            if not out.is_file():
                raise RenderError(f"{argv[0]} exited normally but wrote no image at {{out}} (seed {seed}); "
                                  "check that the command passes {out} as the output file" + _tail(text))
            from lterror.errors import InputError
            from lterror.io import read_image

            try:
                image = read_image(out)
            except InputError as exc:
                raise RenderError(f"{argv[0]} wrote an unreadable image: {exc}" + _tail(text)) from None
        finally:
            out.unlink(missing_ok=True)
        if self.resolution is not None and image.shape[:2] != (self.resolution[1], self.resolution[0]):
            raise RenderError(f"{argv[0]} wrote a {image.shape[1]}x{image.shape[0]} image, but the study asks "
                              f"for {self.resolution[0]}x{self.resolution[1]}; pass {{width}} and {{height}} "
                              "to the renderer")
        if not np.all(np.isfinite(image)):
            bad = int(np.count_nonzero(~np.isfinite(image)))
            raise RenderError(f"{argv[0]} wrote an image with {bad} NaN or infinite values (seed {seed})")
        # the facts the table declares (a command's are unknown unless it does)
        extra = {k: v for k, v in self.facts(self.algorithm).items() if v is not None}
        extra["program"] = self.program
        if self.env.get("DRJIT_LIBLLVM_PATH"):
            extra["drjit_libllvm_path"] = self.env["DRJIT_LIBLLVM_PATH"]
        return RenderResult(image=image, seconds=seconds, cpu_seconds=cpu, threads=self.threads, spp=spp,
                            extra=extra)

    def close(self) -> None:
        tmp = getattr(self, "_tmp", None)
        if tmp is not None:
            self._tmp = None
            tmp.cleanup()

    def abort(self) -> None:
        proc = getattr(self, "_proc", None)
        if proc is not None:
            _kill_group(proc.pid)
        self.close()


def _wait_for_exit(proc: subprocess.Popen, timeout: float | None) -> bool:
    """Wait until ``proc`` has exited, without reaping it (so that its process group id stays
    ours until the group is killed); False if it still runs after ``timeout`` seconds."""
    if timeout is None and hasattr(os, "waitid"):
        os.waitid(os.P_PID, proc.pid, os.WEXITED | os.WNOWAIT)
        return True
    fd = None
    if timeout is not None and hasattr(os, "pidfd_open"):
        with contextlib.suppress(OSError):  # Linux < 5.3
            fd = os.pidfd_open(proc.pid)
    if fd is not None:
        try:
            poller = select.poll()
            poller.register(fd, select.POLLIN)
            return bool(poller.poll(float(timeout) * 1000))  # readable once the process has exited
        finally:
            os.close(fd)
    try:  # elsewhere: wait (reaps it; with a timeout up to 50 ms late)
        proc.wait(timeout)
        return True
    except subprocess.TimeoutExpired:
        return False


def _kill_group(pgid: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, signal.SIGKILL)


def _remove_dead_temp_folders() -> None:
    """Remove this user's ``lterror-cmd-<pid>-*`` folders whose worker is dead (killed before it
    could clean up); a folder whose owner is alive is never touched."""
    root = Path(tempfile.gettempdir())
    try:
        entries = list(os.scandir(root))
    except OSError:
        return
    for e in entries:
        m = _TEMP_NAME.fullmatch(e.name)
        if m is None or pid_alive(int(m.group(1))):
            continue
        try:
            if not e.is_dir(follow_symlinks=False) or e.stat(follow_symlinks=False).st_uid != os.getuid():
                continue
        except OSError:
            continue
        shutil.rmtree(e.path, ignore_errors=True)


def _read_log(path: Path) -> bytes:
    """A renderer's output (its last MiB)."""
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            fh.seek(max(0, fh.tell() - _LOG_READ))
            return fh.read()
    except OSError:
        return b""


def _usable_llvm() -> str | None:
    """The libLLVM (>= 17) the Mitsuba backend's detection chose, or None (none found, or the
    parent's own ``DRJIT_LIBLLVM_PATH`` names an unusable one: the child then inherits it as is)."""
    from lterror.render.llvm import configure_llvm  # does not import drjit

    status = configure_llvm()
    return status.path if status.usable else None


def _llvm_hint(stderr: bytes | str | None, stdout: bytes | str | None, env: dict[str, str]) -> str:
    """A remedy for Dr.Jit's abort on an old libLLVM, when the renderer's output shows it."""
    text = "".join(d.decode("utf-8", "replace") if isinstance(d, bytes) else d for d in (stderr, stdout) if d)
    if "LLVM ERROR" not in text:
        return ""
    # the line itself: the tail is usually LLVM's dump of the instruction DAG that follows it
    line = next(ln for ln in text.splitlines() if "LLVM ERROR" in ln).strip()[:200]
    return (f" after {line!r} (DRJIT_LIBLLVM_PATH={env.get('DRJIT_LIBLLVM_PATH', '')!r}): Mitsuba 3 "
            "needs libLLVM >= 17; install it (Debian/Ubuntu: apt-get install libllvm19) and remove "
            "DRJIT_LIBLLVM_PATH from the environment and the study's env, or set it to that library, or "
            "pass -m scalar_rgb to the mitsuba command")


def _tail(data: bytes | str | None) -> str:
    if not data:
        return ""
    text = data.decode("utf-8", "replace") if isinstance(data, bytes) else data
    text = re.sub(r"\x1b\[[0-9;]*m", "", text).strip()  # renderers colour their logs
    if not text:
        return ""
    return "; its output ends with:\n" + text[-_STDERR_TAIL:]
