"""``generate``: render a study's N short runs per (scene, algorithm), resumably.

Layout of the study directory ``DIR``::

    DIR/manifest.sqlite                               see lterror.manifest
    DIR/runs/<scene>/<algorithm>/<idx:05d>_seed<seed>.exr

Seeds
-----
Run ``idx`` of the ``p``-th (scene, algorithm) pair (study order: scenes outer, algorithms inner)
gets ``derive_seed(study_seed, p, idx)``: the 31-bit key ``p * 2**20 + idx`` through a 4-round
Feistel permutation of 32-bit integers whose round keys are BLAKE2b hashes of the study seed,
cycle-walked into ``[0, 2**31)``. A permutation is injective, so no two runs of a study share a
seed (not merely "unlikely to"); a run's seed does not depend on N, so a study extended with a
larger ``runs`` keeps its seeds; and every seed fits a signed 32-bit integer, which every
renderer's ``--seed`` accepts. Limits: 2**20 runs per pair, 2**11 pairs.

Nothing lost, nothing doubled
-----------------------------
Workers write each EXR to a temporary name (``.<name>.<pid>-<hex>.partial``) and rename it; the
parent marks the row ``done`` only after the file exists, and records its size. On resume, leftover
temporary files are swept, every ``done`` run is checked (its file exists, has the recorded size
and a sound OpenEXR header and line-offset table; with ``verify`` it is decoded in full), a missing
or damaged one is rendered again with its own seed, and only unfinished indices are rendered, each
with its own seed. A failed render is recorded as ``failed`` with its error and
retried with the *same* seed up to ``retries`` times (a new seed would silently drop exactly the
bad runs the method exists to show); remaining failures are reported at the end while the other
runs go on, and a later ``generate`` tries them again. A changed study file is refused on resume,
except a larger ``runs``. One ``generate`` at a time per DIR (a lock file, never followed if it is
a symbolic link). A ``runs/`` folder or a pair folder that is a symbolic link is refused: lterror
writes and sweeps only inside DIR. A full disk stops the study with a
:class:`~lterror.errors.StudyError` (the runs done so far are kept; run it again with more space).

Budget calibration
------------------
An algorithm with ``target_seconds`` is calibrated once per scene, before its runs, with renders
that are not runs (their images are discarded): every worker renders at once (the concurrency of
the runs) and a measurement is the median of their times. The spp grows by doubling (by up to 16x
while far below the target) until a render takes at least the target, then the bracket is bisected
(the midpoint pulled towards the linear interpolation of the two times) until a measurement is
within 10 % of the target, or the bracket is narrower than 10 % of its spp (finer steps would
only measure timing noise); the measured spp closest to the target (in log time) wins. The result
is cached in the manifest's ``calibration`` table and reused on resume.
"""

from __future__ import annotations

import contextlib
import errno
import functools
import hashlib
import math
import os
import stat
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from lterror.errors import RenderError, StudyError
from lterror.executors import Executor, Job, LocalExecutor, Outcome, Task, default_workers
from lterror.manifest import Manifest
from lterror.study import MAX_PAIRS, MAX_RUNS, MAX_WORKERS, Study, load_study

__all__ = ["GenerateSummary", "derive_seed", "generate", "run_filename", "calibrate"]

_RUN_BITS = 20
_SEED_BITS = 31
_CALIBRATION_TOLERANCE = 0.10
_MAX_CALIBRATION_MEASUREMENTS = 14
LOCK_NAME = ".lterror.lock"


@functools.lru_cache(maxsize=64)
def _round_keys(study_seed: int) -> tuple[int, ...]:
    return tuple(int.from_bytes(hashlib.blake2b(f"lterror-seed/{study_seed}/{r}".encode(), digest_size=4).digest(),
                           "little") for r in range(4))


def _feistel32(x: int, keys: tuple[int, ...]) -> int:
    left, right = x >> 16, x & 0xFFFF
    for k in keys:
        f = ((right * 0x9E3779B1) ^ k) & 0xFFFFFFFF
        f = ((f ^ (f >> 15)) * 0x85EBCA6B) & 0xFFFFFFFF
        left, right = right, left ^ ((f >> 16) & 0xFFFF)
    return (left << 16) | right


def derive_seed(study_seed: int, pair: int, idx: int) -> int:
    """The seed of run ``idx`` of the ``pair``-th (scene, algorithm); see the module docstring."""
    if not 0 <= idx < MAX_RUNS or not 0 <= pair < MAX_PAIRS:
        raise ValueError(f"run {idx} of pair {pair} is outside the seed layout ({MAX_RUNS} runs, {MAX_PAIRS} pairs)")
    keys = _round_keys(study_seed)
    x = (pair << _RUN_BITS) | idx
    while True:  # cycle-walking: a permutation of [0, 2**32) restricted to [0, 2**31) stays one
        x = _feistel32(x, keys)
        if x < (1 << _SEED_BITS):
            return x


def run_filename(idx: int, seed: int) -> str:
    return f"{idx:05d}_seed{seed}.exr"


@dataclass
class GenerateSummary:
    """What ``generate`` did.

    ``failed`` lists the runs still failed at the end (dicts with ``scene``, ``algorithm``,
    ``idx``, ``seed``, ``attempts``, ``error``); ``calibrations`` one dict per calibrated pair
    (``scene``, ``algorithm``, ``target_seconds``, ``spp``, ``seconds``, ``cached``,
    ``measurements``); ``damaged`` the done runs found missing or damaged on resume and rendered
    again (dicts with ``scene``, ``algorithm``, ``idx``, ``seed``, ``problem``).
    """

    out: Path
    study: str
    total: int
    done: int
    rendered: int
    skipped: int
    failed: list[dict[str, Any]] = field(default_factory=list)
    calibrations: list[dict[str, Any]] = field(default_factory=list)
    swept: list[Path] = field(default_factory=list)
    damaged: list[dict[str, Any]] = field(default_factory=list)
    verified: bool = False
    workers: int = 0
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.failed and self.done == self.total

    def format(self) -> str:
        lines = [f"study {self.study!r}: {self.done}/{self.total} runs done in {self.out} "
                 f"({self.rendered} rendered now, {self.skipped} already done, {self.workers} workers, "
                 f"{self.seconds:.1f} s)"]
        if self.swept:
            lines.append(f"swept {len(self.swept)} partial file(s) left by an interrupted run")
        if self.damaged:
            lines.append(_damage_note(self.damaged, self.verified))
            lines += [f"  {d['scene']}/{d['algorithm']} #{d['idx']} (seed {d['seed']}): {d['problem']}"
                      for d in self.damaged[:10]]
            if len(self.damaged) > 10:
                lines.append(f"  ... and {len(self.damaged) - 10} more")
        for c in self.calibrations:
            lines.append(f"calibrated {c['scene']}/{c['algorithm']}: target {c['target_seconds']:g} s -> "
                         f"{c['spp']} spp ({c['seconds']:.3f} s measured"
                         + (", cached)" if c["cached"] else f", {len(c['measurements'])} measurements)"))
        if self.failed:
            lines.append(f"{len(self.failed)} run(s) failed after all retries (run `lterror generate` again "
                         "to retry them with the same seeds):")
            for f in self.failed[:20]:
                err = [ln for ln in (f["error"] or "").strip().splitlines() if ln.strip()]
                msg = err[0] if err else ""
                if len(err) > 1:
                    msg += " ... " + err[-1].strip()
                lines.append(f"  {f['scene']}/{f['algorithm']} #{f['idx']} (seed {f['seed']}, "
                             f"{f['attempts']} attempts): {msg}")
            if len(self.failed) > 20:
                lines.append(f"  ... and {len(self.failed) - 20} more (see the manifest's runs table)")
        return "\n".join(lines)


def _damage_note(damaged: list[dict[str, Any]], verified: bool) -> str:
    how = "size, header or full decode" if verified else "size or header"
    return f"{len(damaged)} done run(s) were missing or damaged ({how}) and rendered again with their own seeds"


def _remedy(exc: OSError) -> str:
    """What to do about a failed write in the study folder."""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return "free disk space and run `lterror generate` again (the runs done so far are kept)"
    if exc.errno == errno.EROFS:
        return "the file system is read-only: choose a writable --out folder"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return "no permission to write there: choose another --out folder"
    return "choose another --out folder"


@contextlib.contextmanager
def _lock(out: Path) -> Iterator[None]:
    import fcntl

    path = out / LOCK_NAME
    try:
        out.mkdir(parents=True, exist_ok=True)
        # never through a link: the file persists, and its content is overwritten with our pid
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise StudyError(f"{path} is a symbolic link, not lterror's lock file; lterror does not write "
                             "through it (that would overwrite the file it points to); choose another --out "
                             "folder") from None
        raise StudyError(f"{exc.filename or path}: cannot create the study's lock file ({exc.strerror}); "
                         f"{_remedy(exc)}") from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise StudyError(f"{path} is not a regular file, so not lterror's lock file; choose another --out folder")
    with open(fd, "r+") as fh:  # closing releases the lock (so does any death of the process)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = fh.read().strip() or "?"
            raise StudyError(f"{out}: another `lterror generate` (pid {pid}) is writing this study; wait for "
                             "it or choose another --out") from None
        try:
            fh.truncate()
            fh.write(str(os.getpid()))
            fh.flush()
        except OSError as exc:
            raise StudyError(f"{path}: cannot write the study's lock file ({exc.strerror}); {_remedy(exc)}") from None
        yield


def _refuse_links(out: Path, folders: list[str]) -> None:
    """A symbolic link as ``runs/`` or a pair folder would make lterror write, and sweep partial
    files, outside the study folder."""
    seen = set()
    for rel in folders:
        parts = Path(rel).parts
        for i in range(1, len(parts) + 1):
            p = out.joinpath(*parts[:i])
            if p not in seen and p.is_symlink():
                raise StudyError(f"{p} is a symbolic link; lterror writes and removes files only inside the study "
                                 "folder and does not follow links: make it a real folder, or choose another "
                                 "--out folder")
            seen.add(p)


# scanlines per chunk of each OpenEXR compression (by its code in the header)
_EXR_LINES = {0: 1, 1: 1, 2: 1, 3: 16, 4: 32, 5: 16, 6: 32, 7: 32, 8: 32, 9: 256}
_EXR_MAGIC = b"\x76\x2f\x31\x01"
_EXR_HEADER_MAX = 1 << 20


def _exr_problem(path: Path, size: int | None, resolution: tuple[int, int] | None) -> str | None:
    """What is wrong with a done run's EXR, from its size and its first bytes (None: nothing).

    Reads the header and the line-offset table only, and checks that the last chunk ends inside
    the file: a cut-off file is found even where its size was not recorded (older manifests).
    """
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            return "not a regular file"
        if size is not None and st.st_size != size:
            return f"{st.st_size} bytes, but {size} when it was written"
        with open(path, "rb") as fh:
            return _exr_header_problem(fh, st.st_size, resolution)
    except FileNotFoundError:
        return "the file is missing"
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"


def _exr_header_problem(fh, file_size: int, resolution: tuple[int, int] | None) -> str | None:
    data = bytearray(fh.read(4096))

    def need(n: int) -> bool:  # hold the first n bytes; False if the file or the header is shorter
        while len(data) < n:
            more = fh.read(max(n - len(data), 4096)) if n <= _EXR_HEADER_MAX else b""
            if not more:
                return False
            data.extend(more)
        return True

    def nul(start: int) -> int:
        while (i := data.find(b"\0", start)) < 0:
            if not need(len(data) + 1):
                return -1
        return i

    if not need(8) or data[:4] != _EXR_MAGIC:
        return "not an OpenEXR file (no magic number)"
    version = int.from_bytes(data[4:8], "little")
    pos, attrs = 8, {}
    while True:  # attributes: name\0 type\0 size:int32 value[size]; an empty name ends the header
        name_end = nul(pos)
        if name_end == pos:
            pos += 1
            break
        type_end = nul(name_end + 1) if name_end > 0 else -1
        if type_end < 0 or not need(type_end + 5):
            return "the header is cut off or unreadable"
        n = int.from_bytes(data[type_end + 1:type_end + 5], "little", signed=True)
        if n < 0 or not need(type_end + 5 + n):
            return "the header is cut off or unreadable"
        attrs[bytes(data[pos:name_end])] = bytes(data[type_end + 5:type_end + 5 + n])
        pos = type_end + 5 + n
    if (not {b"channels", b"compression", b"dataWindow"} <= set(attrs) or len(attrs[b"dataWindow"]) != 16
            or len(attrs[b"compression"]) != 1):
        return "the header lacks channels, compression or dataWindow"
    x0, y0, x1, y1 = (int.from_bytes(attrs[b"dataWindow"][i:i + 4], "little", signed=True) for i in range(0, 16, 4))
    width, height = x1 - x0 + 1, y1 - y0 + 1
    if resolution is not None and (width, height) != tuple(resolution):
        return f"{width}x{height} pixels, but the study renders {resolution[0]}x{resolution[1]}"
    lines = _EXR_LINES.get(attrs[b"compression"][0])
    if version & 0x1a00 or lines is None or width < 1 or height < 1:
        return None  # tiled, deep, multi-part or a newer compression: the header is all we check
    chunks = -(-height // lines)
    fh.seek(pos)
    table = fh.read(8 * chunks)
    if len(table) < 8 * chunks:
        return "cut off inside its line-offset table"
    offsets = [int.from_bytes(table[i:i + 8], "little") for i in range(0, len(table), 8)]
    last = max(offsets)
    if min(offsets) < pos + 8 * chunks or last + 8 > file_size:
        return "its line-offset table points outside the file (cut off or overwritten)"
    fh.seek(last + 4)
    n = int.from_bytes(fh.read(4), "little", signed=True)
    if n < 0 or last + 8 + n > file_size:
        return "cut off: its last scanlines are missing"
    return None


def _decode_problem(path: Path) -> str | None:
    """A full decode (``generate --verify``)."""
    from lterror.errors import InputError
    from lterror.io import read_image

    try:
        read_image(path)
    except InputError as exc:
        return f"does not decode: {exc}"
    return None


def _check_resume(man: Manifest, study: Study) -> None:
    import json

    stored = man.study_value("identity")
    if stored is None:
        return
    old, new = json.loads(stored), json.loads(json.dumps(study.identity(), sort_keys=True))
    if old != new:
        keys = sorted({k for k in set(old) | set(new) if old.get(k) != new.get(k)})
        detail = ", ".join(keys)
        if "scene_files" in keys:
            detail += " (a scene file's content changed)"
        raise StudyError(f"{man.root}: the study file changed since these runs were made ({detail} differ); "
                         "only a larger `runs` may change on resume. Use another --out folder for the "
                         "changed study, or restore the file (its old content is in the manifest's study table)")
    old_runs = int(man.study_value("runs") or 0)
    if study.runs < old_runs:
        raise StudyError(f"{man.root}: runs = {study.runs} is smaller than the {old_runs} this study already "
                         f"has; runs may only grow on resume (set runs = {old_runs} or more, or use another --out)")


def _pair_key(pos: int) -> str:
    return f"pair{pos}"


def generate(study: Study | str | os.PathLike, *, out: str | os.PathLike, workers: int | None = None,
             progress: bool = True, executor: Executor | None = None, verify: bool = False) -> GenerateSummary:
    """Render (or resume) a study into ``out``.

    Parameters
    ----------
    study : Study or path-like
        A parsed study or the path of its TOML file.
    out : path-like
        The study directory (created if needed; resumed if it holds this study's manifest).
    workers : int, optional
        Worker processes; default: fill the usable cores given the study's ``threads`` per run.
    progress : bool, optional
        Show a progress bar (runs done, failures, ETA) on stderr.
    executor : Executor, optional
        Run on this executor instead of a new :class:`~lterror.executors.LocalExecutor` (it is not
        closed here).
    verify : bool, optional
        Decode every done run in full before resuming (by default a done run's size and header
        are checked); a run that does not decode is rendered again with its own seed.

    Returns
    -------
    GenerateSummary
        Check ``summary.ok``; ``summary.failed`` lists runs that failed after all retries.

    Raises
    ------
    StudyError
        The study is invalid, or ``out`` holds a different study, or another generate is using it,
        or the disk is full (the runs done so far are kept).
    RenderError
        Budget calibration failed (the renderer cannot render this scene at all).
    """
    t_start = time.perf_counter()
    if not isinstance(study, Study):
        study = load_study(study)
    if workers is not None and not 1 <= workers <= MAX_WORKERS:
        raise StudyError(f"--workers {workers}: give from 1 to {MAX_WORKERS} workers")
    out = Path(out).resolve()
    with _lock(out):
        man = Manifest(out, create=True)
        try:
            return _generate(study, out, man, workers, progress, executor, t_start, verify)
        except OSError as exc:
            if exc.errno not in (errno.ENOSPC, errno.EDQUOT):
                raise
            raise StudyError(f"{exc.filename or out}: {exc.strerror}; {_remedy(exc)}") from None
        finally:
            man.close()


def _generate(study: Study, out: Path, man: Manifest, workers: int | None, progress: bool,
              executor: Executor | None, t_start: float, verify: bool) -> GenerateSummary:
    from lterror.io.atomic import sweep_partials

    _check_resume(man, study)
    pairs = study.pairs()
    _refuse_links(out, [man.relative_folder(s.name, a.name) for s, a in pairs])
    resolutions = {s.name: study.resolution_for(s) for s in study.scenes}
    man.set_study(text=study.text, identity=study.identity(), runs=study.runs,
                  source=str(study.path) if study.path else None,
                  pairs=[{"scene": s.name, "algorithm": a.name, "folder": man.relative_folder(s.name, a.name),
                          "renderer": a.renderer, "spp": a.spp, "target_seconds": a.target_seconds,
                          "reference": str(s.reference) if s.reference else None} for s, a in pairs])
    swept = sweep_partials(out / "runs") if (out / "runs").is_dir() else []

    # what is left to do, per pair, with each index's own seed
    todo: dict[int, list[tuple[int, int]]] = {}
    skipped = 0
    damaged = []
    for pos, (s, a) in enumerate(pairs):
        rows = {r["idx"]: r for r in man.runs(scene=s.name, algorithm=a.name, status=None)}
        left = []
        for idx in range(study.runs):
            seed = derive_seed(study.seed, pos, idx)
            r = rows.get(idx)
            if r is not None and r["seed"] != seed:
                raise StudyError(f"{man.path}: run {s.name}/{a.name} #{idx} has seed {r['seed']}, not {seed}; "
                                 "this manifest was not made from this study; use another --out")
            if r is not None and r["status"] == "done":
                path = out / r["path"]
                problem = _exr_problem(path, r.get("bytes"), resolutions[s.name])
                if problem is None and verify:
                    problem = _decode_problem(path)
                if problem is None:
                    skipped += 1
                    continue
                # rendered again with its own seed; the damaged file is replaced when it is done
                man.forget_run(s.name, a.name, idx, reason=f"{r['path']}: {problem}")
                damaged.append({"scene": s.name, "algorithm": a.name, "idx": idx, "seed": seed, "problem": problem})
            left.append((idx, seed))
        if left:
            todo[pos] = left
    total = study.runs * len(pairs)
    n_todo = sum(len(v) for v in todo.values())
    summary = GenerateSummary(out=out, study=study.name, total=total, done=skipped, rendered=0,
                              skipped=skipped, swept=swept, damaged=damaged, verified=verify)
    if not n_todo:
        summary.calibrations = [_cached_calibration(man, s, a) for s, a in pairs if a.target_seconds]
        summary.seconds = time.perf_counter() - t_start
        return summary

    k = workers if workers is not None else default_workers(study.threads)
    own = executor is None
    ex = executor if executor is not None else LocalExecutor(min(k, n_todo))
    summary.workers = ex.n_workers
    bar = _Progress(total, skipped, enabled=progress)
    if damaged:
        bar.note(_damage_note(damaged, verify))
    try:
        for pos, (s, a) in enumerate(pairs):
            ex.register(Job(key=_pair_key(pos), renderer=a.renderer, scene=s, algorithm=a.options,
                            resolution=resolutions[s.name], threads=study.threads))
        # budgets: fixed, cached, or calibrated now (before any run, under the runs' concurrency)
        budgets: dict[int, int] = {}
        for pos, (s, a) in enumerate(pairs):
            if a.spp is not None:
                budgets[pos] = a.spp
                continue
            cal = _cached_calibration(man, s, a)
            if cal is None and pos in todo:
                bar.note(f"calibrating {s.name}/{a.name} to {a.target_seconds:g} s per run ...")
                cal = calibrate(ex, _pair_key(pos), a.target_seconds, label=f"{s.name}/{a.name}")
                man.save_calibration(scene=s.name, algorithm=a.name, target_seconds=a.target_seconds,
                                     spp=cal["spp"], seconds=cal["seconds"], measurements=cal["measurements"],
                                     workers=ex.n_workers, threads=study.threads,
                                     renderer_version=cal.get("version"))
                cal = {"scene": s.name, "algorithm": a.name, "target_seconds": a.target_seconds,
                       "cached": False, **cal}
                bar.note(f"calibrated {s.name}/{a.name}: {cal['spp']} spp take {cal['seconds']:.3f} s "
                         f"(target {a.target_seconds:g} s, {len(cal['measurements'])} measurements)")
            if cal is not None:
                summary.calibrations.append(cal)
                budgets[pos] = cal["spp"]
                man.set_pair_spp(s.name, a.name, cal["spp"])

        attempts: dict[tuple[int, int], int] = {}
        for pos, left in todo.items():
            s, a = pairs[pos]
            folder = out / man.relative_folder(s.name, a.name)
            folder.mkdir(parents=True, exist_ok=True)
            for idx, seed in left:
                ex.submit(Task(job=_pair_key(pos), seed=seed, spp=budgets[pos],
                               out=str(folder / run_filename(idx, seed)), tag=(pos, idx)))
        for o in ex.as_completed():
            pos, idx = o.task.tag
            s, a = pairs[pos]
            path = Path(o.task.out)
            rel = path.relative_to(out).as_posix()
            common = dict(scene=s.name, algorithm=a.name, idx=idx, seed=o.task.seed, path=rel,
                          renderer=a.renderer, renderer_version=o.version)
            if o.disk_full:  # not the run's fault: every further run would fail the same way
                raise StudyError(f"{path}: the disk is full ({o.error.splitlines()[0]}); free disk space and run "
                                 f"`lterror generate` again (the {summary.done} runs done are kept)")
            size = path.stat().st_size if o.ok and path.is_file() else None
            if o.ok and size is None:  # the row is done only once the file exists
                o.ok, o.error = False, f"the worker reported success but {rel} does not exist"
            if o.ok:
                man.record_run(status="done", spp=o.spp, seconds=o.seconds, threads=o.threads, bytes=size,
                               cpu_seconds=o.cpu_seconds, extra={**o.extra, "worker": o.worker}, **common)
                summary.rendered += 1
                summary.done += 1
                bar.advance(ok=True)
                continue
            n = man.record_run(status="failed", spp=o.task.spp, error=o.error, threads=study.threads,
                               extra={"worker": o.worker}, **common)
            attempts[(pos, idx)] = attempts.get((pos, idx), 0) + 1
            if attempts[(pos, idx)] <= study.retries:
                ex.submit(o.task)  # the same seed: a new one would hide exactly the bad runs
                bar.advance(ok=False, retry=True)
            else:
                summary.failed.append({"scene": s.name, "algorithm": a.name, "idx": idx, "seed": o.task.seed,
                                       "attempts": n, "error": o.error})
                bar.advance(ok=False)
    finally:
        bar.close()
        if own:
            ex.close()
    summary.seconds = time.perf_counter() - t_start
    return summary


def _cached_calibration(man: Manifest, s, a) -> dict[str, Any] | None:
    c = man.calibration(s.name, a.name)
    if c is None or not math.isclose(c["target_seconds"], a.target_seconds):
        return None
    return {"scene": s.name, "algorithm": a.name, "target_seconds": a.target_seconds, "spp": c["spp"],
            "seconds": c["seconds"], "measurements": c["measurements"], "cached": True}


def calibrate(ex: Executor, job: str, target: float, *, label: str = "",
              tolerance: float = _CALIBRATION_TOLERANCE) -> dict[str, Any]:
    """Find the spp whose render takes about ``target`` seconds (see the module docstring).

    Returns a dict with ``spp``, ``seconds`` (its measured time), ``measurements`` (list of
    ``{"spp", "seconds", "all"}``) and ``version``.
    """
    measurements: list[dict[str, Any]] = []
    version = None

    def measure(spp: int) -> tuple[int, float]:
        """Render at ``spp`` on every worker; the budget really rendered and its median time.

        A backend may render more than asked (a sampler's minimum, structured samplers rounding
        up): the search goes on from what was rendered, not from what was asked.
        """
        nonlocal version
        seed = (1 << 31) - 1 - len(measurements)  # not a run: its image is discarded
        outs: list[Outcome] = ex.broadcast(Task(job=job, seed=seed, spp=spp, out=None))
        bad = [o for o in outs if not o.ok]
        if bad:
            raise RenderError(f"calibration of {label} failed at {spp} spp: {bad[0].error}")
        times = [float(o.seconds) for o in outs]
        version = outs[0].version
        rendered = max([spp] + [int(o.spp) for o in outs if o.spp is not None])
        t = statistics.median(times)
        measurements.append({"spp": rendered, "seconds": t, "all": times})
        return rendered, t

    def close_enough(t: float) -> bool:
        return abs(t - target) <= tolerance * target

    spp, t = measure(1)
    lo: tuple[int, float] | None = None
    while t < target and not close_enough(t) and len(measurements) < _MAX_CALIBRATION_MEASUREMENTS:
        lo = (spp, t)
        ratio = target / max(t, 1e-6)
        factor = 2 if ratio < 4 else min(16, 2 ** int(math.log2(ratio) - 1))  # coarse while far below
        spp, t = measure(spp * factor)
    hi = (spp, t)
    if lo is not None and not close_enough(t):
        # stop once the bracket is narrower than the tolerance: the target's time lies between its
        # ends, so one of them is close enough, and finer steps would measure the machine's timing
        # noise (on a loaded machine that kept measurements outside 10 % for 12 renders)
        while (hi[0] - lo[0] > max(1.0, lo[0] * tolerance)
               and len(measurements) < _MAX_CALIBRATION_MEASUREMENTS):
            span = hi[0] - lo[0]
            guess = lo[0] + (target - lo[1]) / max(hi[1] - lo[1], 1e-9) * span
            mid = int(round(min(max(guess, lo[0] + span / 4), hi[0] - span / 4)))
            mid = min(max(mid, lo[0] + 1), hi[0] - 1)
            mid, tm = measure(mid)
            if close_enough(tm) or mid >= hi[0]:
                break
            if tm < target:
                lo = (mid, tm)
            else:
                hi = (mid, tm)
    best = min(measurements, key=lambda m: abs(math.log(max(m["seconds"], 1e-9) / target)))
    return {"spp": int(best["spp"]), "seconds": float(best["seconds"]), "measurements": measurements,
            "version": version}


class _Progress:
    """A rich progress bar on stderr (runs done, failures, ETA), or nothing."""

    def __init__(self, total: int, done: int, *, enabled: bool):
        self.enabled = enabled
        self.failures = 0
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                   TimeRemainingColumn)

        self.console = Console(stderr=True)
        self.progress = Progress(TextColumn("runs"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("[red]{task.fields[failures]} failed"), TimeElapsedColumn(),
                                 TextColumn("ETA"), TimeRemainingColumn(), console=self.console)
        self.progress.start()
        self.task = self.progress.add_task("runs", total=total, completed=done, failures=0)

    def note(self, text: str) -> None:
        if self.enabled:
            self.progress.console.print(text)

    def advance(self, *, ok: bool, retry: bool = False) -> None:
        if not ok and not retry:
            self.failures += 1
        if self.enabled:
            self.progress.update(self.task, advance=1 if ok else 0, failures=self.failures)

    def close(self) -> None:
        if self.enabled:
            self.progress.stop()
