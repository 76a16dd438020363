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
``env`` (a table of extra environment variables), ``cwd`` (working directory; default the scene
file's folder). Templates for pbrt-v4 and Mitsuba 0.6 are in ``docs/generation.md``.

libLLVM
    Mitsuba 3's own ``mitsuba`` command picks a libLLVM by itself and, on a machine whose first
    match is Debian 12's libLLVM 15, aborts at the first render (``LLVM ERROR: Cannot select ...
    fminimum``). So every command's environment gets ``DRJIT_LIBLLVM_PATH`` set to the library
    :func:`lterror.render.mitsuba.configure_llvm` chose for the in-process backend (libLLVM >= 17),
    unless the study's ``env`` sets it or none was found; the variable means nothing to other
    renderers. The value used is recorded in each run's ``extra``.
"""

from __future__ import annotations

import os
import re
import resource
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from lterror.errors import RenderError, StudyError
from lterror.render.base import RenderBackend, RenderResult

__all__ = ["CommandBackend", "PLACEHOLDERS", "expand"]

PLACEHOLDERS = ("scene", "seed", "spp", "out", "threads", "width", "height")
_FIELD = re.compile(r"\{\{|\}\}|\{([^{}]*)\}")
_STDERR_TAIL = 2000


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
    option_keys = frozenset({"command", "output", "env", "cwd"})  # timeout: a key of every algorithm
    #: every run is a new process: an untimed render per new budget (see executors) warms nothing
    warm_per_budget = False

    @classmethod
    def validate(cls, algorithm: dict[str, Any], *, threads: int = 1) -> None:
        cmd = algorithm.get("command")
        if cmd is None:
            raise StudyError('command is missing; give the renderer\'s argument list, e.g. command = '
                             '["pbrt", "--seed", "{seed}", "--spp", "{spp}", "--outfile", "{out}", "{scene}"]')
        if not isinstance(cmd, list) or not cmd or not all(isinstance(a, str) for a in cmd):
            raise StudyError(f"command = {cmd!r} must be a non-empty list of strings (one per argument; it "
                             "is not run through a shell)")
        used = set()
        for arg in cmd:
            for f in _fields(arg):
                if f not in PLACEHOLDERS:
                    raise StudyError(f"command: unknown placeholder {{{f}}} in {arg!r}; allowed values: "
                                     + ", ".join("{" + p + "}" for p in PLACEHOLDERS)
                                     + " (write {{ and }} for literal braces)")
                used.add(f)
        for needed in ("out", "seed"):
            if needed not in used:
                raise StudyError(f"command must contain {{{needed}}}: "
                                 + ("the renderer has to write the image where lterror reads it"
                                    if needed == "out" else
                                    "every run needs its own seed, or all runs are the same image"))
        if "spp" not in used:
            raise StudyError("command must contain {spp}: the run's budget has to reach the renderer")
        if shutil.which(expand(cmd[0], {p: "" for p in PLACEHOLDERS})) is None and not Path(cmd[0]).is_file():
            raise StudyError(f"command[0] = {cmd[0]!r} is not an executable on PATH; give its full path")
        out = algorithm.get("output", "exr")
        if out not in ("exr", "pfm"):
            raise StudyError(f"output = {out!r} is not known; allowed values: exr, pfm")
        timeout = algorithm.get("timeout")
        if timeout is not None and (isinstance(timeout, bool) or not isinstance(timeout, (int, float))
                                    or timeout <= 0):
            raise StudyError(f"timeout = {timeout!r} must be a positive number of seconds")
        env = algorithm.get("env", {})
        if not isinstance(env, dict) or not all(isinstance(v, str) for v in env.values()):
            raise StudyError(f"env = {env!r} must be a table of strings")

    @classmethod
    def version(cls) -> str:
        return "command"

    def prepare(self, scene: Any, algorithm: dict[str, Any], *, resolution: tuple[int, int] | None,
                threads: int) -> None:
        if not isinstance(scene, (str, os.PathLike)):
            raise RenderError("the command renderer needs a scene file ([[scene]] file = ...), not a "
                              "built-in scene")
        self.validate(algorithm)
        self.scene = Path(scene)
        self.template = list(algorithm["command"])
        self.output = algorithm.get("output", "exr")
        self.timeout = algorithm.get("timeout")
        self.env = {**os.environ, **algorithm.get("env", {})}
        if "DRJIT_LIBLLVM_PATH" not in algorithm.get("env", {}):
            llvm = _usable_llvm()
            if llvm is not None:
                self.env["DRJIT_LIBLLVM_PATH"] = llvm
        self.cwd = Path(algorithm.get("cwd") or self.scene.parent)
        self.resolution = resolution
        self.threads = int(threads)
        self.program = shutil.which(self.template[0]) or self.template[0]
        self._tmp = tempfile.TemporaryDirectory(prefix="lterror-cmd-")

    def warmup(self) -> None:
        """Nothing to warm up: every run is a fresh process (file caches warm on the first run)."""

    def argv(self, *, seed: int, spp: int, out: Path) -> list[str]:
        w, h = self.resolution if self.resolution is not None else ("", "")
        values = {"scene": self.scene, "seed": seed, "spp": spp, "out": out, "threads": self.threads,
                  "width": w, "height": h}
        return [expand(a, values) for a in self.template]

    def render(self, *, seed: int, spp: int) -> RenderResult:
        out = Path(self._tmp.name) / f"run_seed{seed}.{self.output}"
        argv = self.argv(seed=seed, spp=spp, out=out)
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, cwd=self.cwd, env=self.env, timeout=self.timeout)
        except FileNotFoundError:
            raise RenderError(f"cannot run {argv[0]!r}: no such program; give the full path in command[0]") from None
        except subprocess.TimeoutExpired as exc:
            raise RenderError(f"{argv[0]} took longer than timeout = {self.timeout} s (seed {seed}, spp {spp})"
                              + _tail(exc.stderr)) from None
        seconds = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        try:
            if proc.returncode != 0:
                raise RenderError(f"{argv[0]} exited with status {proc.returncode} (seed {seed}, spp {spp})"
                                  + _llvm_hint(proc.stderr, proc.stdout, self.env)
                                  + _tail(proc.stderr or proc.stdout))
            if not out.is_file():
                raise RenderError(f"{argv[0]} exited normally but wrote no image at {{out}} (seed {seed}); "
                                  "check that the command passes {out} as the output file"
                                  + _tail(proc.stderr or proc.stdout))
            from lterror.errors import InputError
            from lterror.io import read_image

            try:
                image = read_image(out)
            except InputError as exc:
                raise RenderError(f"{argv[0]} wrote an unreadable image: {exc}" + _tail(proc.stderr)) from None
        finally:
            out.unlink(missing_ok=True)
        if self.resolution is not None and image.shape[:2] != (self.resolution[1], self.resolution[0]):
            raise RenderError(f"{argv[0]} wrote a {image.shape[1]}x{image.shape[0]} image, but the study asks "
                              f"for {self.resolution[0]}x{self.resolution[1]}; pass {{width}} and {{height}} "
                              "to the renderer")
        if not np.all(np.isfinite(image)):
            bad = int(np.count_nonzero(~np.isfinite(image)))
            raise RenderError(f"{argv[0]} wrote an image with {bad} NaN or infinite values (seed {seed})")
        extra = {"program": self.program}
        if self.env.get("DRJIT_LIBLLVM_PATH"):
            extra["drjit_libllvm_path"] = self.env["DRJIT_LIBLLVM_PATH"]
        return RenderResult(image=image, seconds=seconds, cpu_seconds=cpu, threads=self.threads, spp=spp,
                            extra=extra)

    def close(self) -> None:
        tmp = getattr(self, "_tmp", None)
        if tmp is not None:
            tmp.cleanup()
            self._tmp = None


def _usable_llvm() -> str | None:
    """The libLLVM (>= 17) the Mitsuba backend's detection chose, or None (none found, or the
    parent's own ``DRJIT_LIBLLVM_PATH`` names an unusable one: the child then inherits it as is)."""
    from lterror.render.mitsuba import configure_llvm  # does not import drjit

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
