"""``generate``: render a study's N short runs per (scene, algorithm), resumably.

Layout of the study directory ``DIR``::

    DIR/manifest.sqlite                               see lterror.manifest
    DIR/runs/<scene>/<algorithm>/<idx:05d>_seed<seed>.exr
    DIR/references/<scene>/<idx:05d>_seed<seed>.exr     the runs of a reference lterror renders
    DIR/references/<scene>.{exr,variance.npy,variance-Y.npy,json}  that reference: mean, variance, record

Seeds
-----
Run ``idx`` of the ``p``-th (scene, algorithm) pair (study order: scenes outer, algorithms inner)
gets ``derive_seed(study_seed, p, idx)``: the 31-bit key ``p * 2**20 + idx`` through a 4-round
Feistel permutation of 32-bit integers whose round keys are BLAKE2b hashes of the study seed,
cycle-walked into ``[0, 2**31)``. A permutation is injective, so no two runs of a study share a
seed (not merely "unlikely to"); a run's seed does not depend on N, so a study extended with a
larger ``runs`` keeps its seeds; and every seed fits a signed 32-bit integer, which every
renderer's ``--seed`` accepts. Limits: 2**20 runs per pair, 2**11 pairs. A budget ladder's rung
``m`` (``budgets = [...]``) is a pair of its own (its own folder ``runs/<scene>/<algorithm>@<m>x``,
:func:`lterror.naming.algorithm_stem`) whose run ``idx`` takes the key ``(m - 1) * 2**15 + idx``
of its algorithm's block (:func:`run_seed`): rung 1 is the algorithm's own runs, and a rung added
on resume is the only one rendered.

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

References lterror renders
--------------------------
A scene with ``reference = { algorithm = "pt", spp = 1024, runs = 8 }`` gets a reference whose
own noise is known: ``runs`` (M) independent runs of that ``[[algorithm]]`` (its renderer and
settings, ``spp`` as the budget) rendered by the same workers as their own jobs, stored as
``DIR/references/<scene>/<idx:05d>_seed<seed>.exr`` and recorded in the manifest's
``reference_runs`` table (not runs of any pair: the analysis does not count them), resumable,
checked, retried with the same seed and bounded by the algorithm's ``timeout`` (or the table's)
exactly like the runs. Run ``idx`` of the reference of the ``i``-th scene gets
``derive_seed(study_seed, P + i, idx)`` (:func:`reference_seed`) with ``P`` the number of
(scene, algorithm) pairs: a block of the seed layout after every pair's, so no reference seed is
a run's. Once all M are done (in the same ``generate``, or a later one that finds the files
below missing or stale), the reference is written atomically, accumulated in float64:
``DIR/references/<scene>.exr`` (the mean, RGB float32), ``<scene>.variance.npy`` (float64
``(H, W, C)``: the per-pixel variance of that mean, the unbiased sample variance of the M runs
over M), ``<scene>.variance-Y.npy`` (float64 ``(H, W)``: the same for the luminance, whose
variance the channels' alone do not give) and ``<scene>.json`` (what it is: algorithm, spp,
runs, seeds, seconds, renderer, and the file names; written last), and the scene's pairs get ``reference =
"references/<scene>.exr"`` in the manifest, which ``lterror analyze DIR`` then uses. On resume a
changed ``algorithm`` or ``spp`` of the table is refused; a larger ``runs`` extends it (the seeds
do not depend on M).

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
from lterror.manifest import Manifest, now_utc
from lterror.study import (MAX_LADDER_RUNS, MAX_MULTIPLE, MAX_PAIRS, MAX_RUNS, MAX_WORKERS, Study, load_study, reference_files,
                           reference_options)
from lterror.studydir import StudyDir

__all__ = ["GenerateSummary", "derive_seed", "run_seed", "reference_seed", "generate", "run_filename", "calibrate"]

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


def run_seed(study_seed: int, pair: int, idx: int, *, multiple: int = 1) -> int:
    """The seed of run ``idx`` of rung ``multiple`` of the ``pair``-th (scene, algorithm)'s budget
    ladder: the key ``(multiple - 1) * 2**15 + idx`` of the pair's seed block. Rung 1 is the
    algorithm's own runs (``derive_seed(study_seed, pair, idx)``); the study allows at most 2**15
    runs and multiples up to 32 with a ladder (lterror.study), so no two runs share a key, and a
    rung added later keeps every other rung's seeds. A progressive renderer's rung is therefore
    a fresh run with its own seed, not a continuation of a shorter one."""
    if multiple != 1 and not (1 <= multiple <= MAX_MULTIPLE and 0 <= idx < MAX_LADDER_RUNS):
        raise ValueError(f"run {idx} of rung {multiple} is outside the ladders' seed layout")
    return derive_seed(study_seed, pair, (multiple - 1) * MAX_LADDER_RUNS + idx)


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

    ``references`` has one dict per reference lterror renders (``[[scene]] reference = {...}``):
    ``scene``, ``algorithm``, ``spp``, ``runs``, ``done``, ``rendered`` (now), ``skipped``,
    ``mean`` (its EXR relative to DIR once written, else None) and ``written`` (now). Reference
    runs are not counted in ``total``/``done``/``rendered``/``skipped`` (those are the study's
    runs); those that failed after all retries are in ``failed`` with ``"reference": True``
    (``algorithm`` is the one they are rendered with), damaged ones in ``damaged`` likewise.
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
    references: list[dict[str, Any]] = field(default_factory=list)
    verified: bool = False
    workers: int = 0
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return (not self.failed and self.done == self.total
                and all(r["done"] == r["runs"] and r["mean"] is not None for r in self.references))

    def format(self) -> str:
        lines = [f"study {self.study!r}: {self.done}/{self.total} runs done in {self.out} "
                 f"({self.rendered} rendered now, {self.skipped} already done, {self.workers} workers, "
                 f"{self.seconds:.1f} s)"]
        if self.swept:
            lines.append(f"swept {len(self.swept)} partial file(s) left by an interrupted run")
        if self.damaged:
            lines.append(_damage_note(self.damaged, self.verified))
            lines += [f"  {_run_label(d)} #{d['idx']} (seed {d['seed']}): {d['problem']}"
                      for d in self.damaged[:10]]
            if len(self.damaged) > 10:
                lines.append(f"  ... and {len(self.damaged) - 10} more")
        for c in self.calibrations:
            lines.append(f"calibrated {c['scene']}/{c['algorithm']}: target {c['target_seconds']:g} s -> "
                         f"{c['spp']} spp ({c['seconds']:.3f} s measured"
                         + (", cached)" if c["cached"] else f", {len(c['measurements'])} measurements)"))
        for r in self.references:
            line = (f"reference of {r['scene']}: {r['runs']} runs at {r['spp']} spp ({r['algorithm']}), "
                    f"{r['done']} done ({r['rendered']} rendered now)")
            if r["mean"] is not None and r["done"] == r["runs"]:
                line += (f" -> {r['mean']} (mean; " + ("written now" if r["written"] else "up to date")
                         + ", with its per-pixel variance and a .json beside it)")
            elif r["mean"] is not None:
                line += f"; {r['mean']} is still the mean of fewer runs"
            lines.append(line)
        if self.failed:
            lines.append(f"{len(self.failed)} run(s) failed after all retries (run `lterror generate` again "
                         "to retry them with the same seeds):")
            for f in self.failed[:20]:
                err = [ln for ln in (f["error"] or "").strip().splitlines() if ln.strip()]
                msg = err[0] if err else ""
                if len(err) > 1:
                    msg += " ... " + err[-1].strip()
                lines.append(f"  {_run_label(f)} #{f['idx']} (seed {f['seed']}, "
                             f"{f['attempts']} attempts): {msg}")
            if len(self.failed) > 20:
                lines.append(f"  ... and {len(self.failed) - 20} more (see the manifest's runs table)")
        return "\n".join(lines)


def _run_label(d: dict[str, Any]) -> str:
    return f"reference of {d['scene']} ({d['algorithm']})" if d.get("reference") else f"{d['scene']}/{d['algorithm']}"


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
    stored = man.references()
    for i, s in enumerate(study.scenes):
        new, old = s.rendered_reference, stored.get(s.name)
        if new is None or old is None:
            continue  # a reference added to a study, or one not rendered any more (its runs are kept)
        at = f"scene[{i}].reference"
        for key in ("algorithm", "spp"):
            if old.get(key) != getattr(new, key):
                raise StudyError(f"{man.root}: {at}.{key} = {getattr(new, key)!r}, but the reference runs of "
                                 f"{s.name!r} in this study were rendered with {key} = {old.get(key)!r}; a rendered "
                                 f"reference's table may change on resume only in a larger `runs`. Restore "
                                 f"{key} = {old.get(key)!r}, or use another --out folder")
        if new.runs < int(old.get("runs", 0)):
            raise StudyError(f"{man.root}: {at}.runs = {new.runs} is smaller than the {old['runs']} reference runs "
                             f"of {s.name!r} this study already has; they may only grow on resume (set runs = "
                             f"{old['runs']} or more, or use another --out)")


def _pair_key(pos: int) -> str:
    return f"pair{pos}"


def generate(study: Study | str | os.PathLike, *, out: str | os.PathLike, workers: int | None = None,
             progress: bool = True, executor: Executor | None = None, verify: bool = False,
             client=None, journal: str = "auto") -> GenerateSummary:
    """Render (or resume) a study into ``out``.

    Parameters
    ----------
    study : Study or path-like
        A parsed study or the path of its TOML file.
    out : path-like
        The study directory (created if needed; resumed if it holds this study's manifest).
    workers : int, optional
        Worker processes; default: fill the usable cores given the most ``threads`` per run of any
        algorithm (:meth:`Study.max_threads`).
    progress : bool, optional
        Show a progress bar (runs done, failures, ETA) on stderr.
    executor : Executor, optional
        Run on this executor instead of a new :class:`~lterror.executors.LocalExecutor` (it is not
        closed here).
    verify : bool, optional
        Decode every done run in full before resuming (by default a done run's size and header
        are checked); a run that does not decode is rendered again with its own seed.
    client : distributed.Client, optional
        Render on this Dask cluster (:class:`~lterror.executors.dask.DaskExecutor`; one task per
        run, each worker writes its runs into ``out``, which every worker must reach; the client
        is not closed here). ``workers`` is then ignored: the cluster's worker threads are the
        workers.
    journal : {"auto", "wal", "delete"}, optional
        The manifest's SQLite journal (:class:`~lterror.manifest.Manifest`): ``"auto"`` uses the
        rollback journal on a network file system, where WAL is unsafe, and WAL elsewhere.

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
        man = Manifest(out, create=True, journal=journal)
        made = None
        try:
            if executor is None and client is not None:
                from lterror.executors.dask import DaskExecutor

                executor = made = DaskExecutor(client)
            return _generate(study, out, man, workers, progress, executor, t_start, verify)
        except OSError as exc:
            if exc.errno not in (errno.ENOSPC, errno.EDQUOT):
                raise
            raise StudyError(f"{exc.filename or out}: {exc.strerror}; {_remedy(exc)}") from None
        finally:
            man.close()
            if made is not None:
                made.close()


def _generate(study: Study, out: Path, man: Manifest, workers: int | None, progress: bool,
              executor: Executor | None, t_start: float, verify: bool) -> GenerateSummary:
    from lterror.io.atomic import sweep_partials

    _check_resume(man, study)
    pairs = study.rendered_pairs()  # (seed block, scene, algorithm or a ladder's rung)
    refs = _rendered_references(study)
    _refuse_links(out, [man.relative_folder(s.name, a.name) for _, s, a in pairs]
                  + [f"{REFERENCES_FOLDER}/{r.scene.slug}" for r in refs])
    resolutions = {s.name: study.resolution_for(s) for s in study.scenes}
    # a rendered reference is the scene's reference once its files are written (and stay usable)
    usable = {r.scene.name: _reference_usable(out, r, resolutions[r.scene.name]) for r in refs}
    scene_reference = {s.name: (str(s.reference) if s.reference else
                                _reference_relpath(s) if usable.get(s.name) else None) for s in study.scenes}
    man.set_study(text=study.text, identity=study.identity(), runs=study.runs,
                  source=str(study.path) if study.path else None,
                  pairs=[{"scene": s.name, "algorithm": a.name, "folder": man.relative_folder(s.name, a.name),
                          "renderer": a.renderer, "spp": a.spp, "target_seconds": a.target_seconds,
                          "reference": scene_reference[s.name]} for _, s, a in pairs])
    if refs:
        man.set_references(study.references())
    swept = [p for folder in ("runs", REFERENCES_FOLDER) if (out / folder).is_dir()
             for p in sweep_partials(out / folder)]

    # what is left to do, per pair, with each index's own seed
    todo: dict[int, list[tuple[int, int]]] = {}
    skipped = 0
    damaged = []
    for pos, (block, s, a) in enumerate(pairs):
        rows = {r["idx"]: r for r in man.runs(scene=s.name, algorithm=a.name, status=None)}
        left = []
        for idx in range(study.runs):
            seed = run_seed(study.seed, block, idx, multiple=a.multiple)
            r = rows.get(idx)
            sound, problem = _previous(r, seed, f"run {s.name}/{a.name} #{idx}", man, out, resolutions[s.name], verify)
            if sound:
                skipped += 1
                continue
            if problem is not None:  # rendered again with its own seed; the file is replaced when done
                man.forget_run(s.name, a.name, idx, reason=f"{r['path']}: {problem}")
                damaged.append({"scene": s.name, "algorithm": a.name, "idx": idx, "seed": seed, "problem": problem})
            left.append((idx, seed))
        if left:
            todo[pos] = left
    # the same for the runs of the references lterror renders (not runs of any pair)
    for r in refs:
        s = r.scene
        rows = {row["idx"]: row for row in man.reference_runs(scene=s.name, status=None)}
        for idx, seed in enumerate(r.seeds):
            row = rows.get(idx)
            sound, problem = _previous(row, seed, f"reference run {s.name} #{idx}", man, out, resolutions[s.name],
                                       verify)
            if sound:
                r.skipped += 1
                continue
            if problem is not None:
                man.forget_reference_run(s.name, idx, reason=f"{row['path']}: {problem}")
                damaged.append({"scene": s.name, "algorithm": r.algorithm.name, "idx": idx, "seed": seed,
                                "problem": problem, "reference": True})
            r.todo.append((idx, seed))
    total = study.runs * len(pairs)
    n_todo = sum(len(v) for v in todo.values()) + sum(len(r.todo) for r in refs)
    summary = GenerateSummary(out=out, study=study.name, total=total, done=skipped, rendered=0,
                              skipped=skipped, swept=swept, damaged=damaged, verified=verify)
    for r in refs:  # all its runs rendered before: write its files if they are missing or stale
        if not r.todo and not _reference_usable(out, r, resolutions[r.scene.name], complete=True):
            _write_reference(out, man, study, r, summary)
    summary.references = [r.report() for r in refs]
    if not n_todo:
        summary.calibrations = [_cached_calibration(man, s, a) for _, s, a in pairs if a.target_seconds]
        summary.seconds = time.perf_counter() - t_start
        return summary

    k = workers if workers is not None else default_workers(study.max_threads())
    own = executor is None
    ex = executor if executor is not None else LocalExecutor(min(k, n_todo))
    ex.check_folder(out)  # the workers write the runs: each must reach this folder (on a cluster)
    summary.workers = ex.n_workers
    bar = _Progress(total, skipped, enabled=progress,
                    references=(sum(r.spec.runs for r in refs), sum(r.skipped for r in refs)) if refs else None)
    if damaged:
        bar.note(_damage_note(damaged, verify))
    for r in refs:
        bar.note(f"{r.spec.describe(r.scene.name)}: {r.skipped} done, {len(r.todo)} to render")
    try:
        for pos, (_, s, a) in enumerate(pairs):
            ex.register(Job(key=_pair_key(pos), renderer=a.renderer, scene=s, algorithm=a.options,
                            resolution=resolutions[s.name], threads=a.threads))
        for r in refs:
            ex.register(Job(key=r.job, renderer=r.algorithm.renderer, scene=r.scene,
                            algorithm=reference_options(r.algorithm, r.spec), resolution=resolutions[r.scene.name],
                            threads=r.algorithm.threads, timed=False))
        # budgets: fixed, cached, or calibrated now (before any run, under the runs' concurrency)
        budgets: dict[int, int] = {}
        for pos, (_, s, a) in enumerate(pairs):
            if a.spp is not None:
                budgets[pos] = a.spp
                continue
            cal = _cached_calibration(man, s, a)
            if cal is None and pos in todo:
                bar.note(f"calibrating {s.name}/{a.name} to {a.target_seconds:g} s per run ...")
                cal = calibrate(ex, _pair_key(pos), a.target_seconds, label=f"{s.name}/{a.name}")
                man.save_calibration(scene=s.name, algorithm=a.name, target_seconds=a.target_seconds,
                                     spp=cal["spp"], seconds=cal["seconds"], measurements=cal["measurements"],
                                     workers=ex.n_workers, threads=a.threads,
                                     renderer_version=cal.get("version"))
                cal = {"scene": s.name, "algorithm": a.name, "target_seconds": a.target_seconds,
                       "cached": False, **cal}
                bar.note(f"calibrated {s.name}/{a.name}: {cal['spp']} spp take {cal['seconds']:.3f} s "
                         f"(target {a.target_seconds:g} s, {len(cal['measurements'])} measurements)")
            if cal is not None:
                summary.calibrations.append(cal)
                budgets[pos] = cal["spp"]
                man.set_pair_spp(s.name, a.name, cal["spp"])

        # the reference runs first: they are the long ones, so the workers end together
        for i, r in enumerate(refs):
            folder = out / REFERENCES_FOLDER / r.scene.slug
            folder.mkdir(parents=True, exist_ok=True)
            for idx, seed in r.todo:
                ex.submit(Task(job=r.job, seed=seed, spp=r.spec.spp, out=str(folder / run_filename(idx, seed)),
                               tag=("reference", i, idx)))
        for pos, left in todo.items():
            _, s, a = pairs[pos]
            folder = out / man.relative_folder(s.name, a.name)
            folder.mkdir(parents=True, exist_ok=True)
            for idx, seed in left:
                ex.submit(Task(job=_pair_key(pos), seed=seed, spp=budgets[pos],
                               out=str(folder / run_filename(idx, seed)), tag=(pos, idx)))
        attempts: dict[tuple, int] = {}
        for o in ex.as_completed():
            path = Path(o.task.out)
            rel = path.relative_to(out).as_posix()
            if o.disk_full:  # not the run's fault: every further run would fail the same way
                raise StudyError(f"{path}: the disk is full ({o.error.splitlines()[0]}); free disk space and run "
                                 f"`lterror generate` again (the {summary.done} runs done are kept)")
            if o.unreachable:  # a cluster worker without the shared folder: every run there would fail
                raise StudyError(f"{o.error}; put the study folder on a file system every worker shares, or stop "
                                 f"that worker, and run `lterror generate` again (the {summary.done} runs done are kept)")
            size = path.stat().st_size if o.ok and path.is_file() else None
            if o.ok and size is None:  # the row is done only once the file exists
                o.ok, o.error = False, f"the worker reported success but {rel} does not exist"
            reference = o.task.tag[0] == "reference"
            if reference:
                r = refs[o.task.tag[1]]
                idx = o.task.tag[2]
                s, a = r.scene, r.algorithm
                record = functools.partial(man.record_reference_run, scene=s.name, algorithm=a.name, idx=idx,
                                           seed=o.task.seed, path=rel, renderer=a.renderer,
                                           renderer_version=o.version, host=o.host)
            else:
                pos, idx = o.task.tag
                _, s, a = pairs[pos]
                record = functools.partial(man.record_run, scene=s.name, algorithm=a.name, idx=idx,
                                           seed=o.task.seed, path=rel, renderer=a.renderer,
                                           renderer_version=o.version, host=o.host)
            if o.ok:
                record(status="done", spp=o.spp, seconds=o.seconds, threads=o.threads, bytes=size,
                       cpu_seconds=o.cpu_seconds, extra={**o.extra, "worker": o.worker})
                bar.advance(ok=True, reference=reference)
                if not reference:
                    summary.rendered += 1
                    summary.done += 1
                    continue
                r.rendered += 1
                if r.rendered + r.skipped == r.spec.runs:  # the last of its runs: the reference is ready
                    _write_reference(out, man, study, r, summary)
                    if r.mean is not None:
                        bar.note(f"{r.spec.describe(s.name)}: written to {r.mean}")
                continue
            n = record(status="failed", spp=o.task.spp, error=o.error, threads=a.threads,
                       extra={"worker": o.worker})
            attempts[o.task.tag] = attempts.get(o.task.tag, 0) + 1
            if attempts[o.task.tag] <= study.retries:
                ex.submit(o.task)  # the same seed: a new one would hide exactly the bad runs
                bar.advance(ok=False, retry=True, reference=reference)
            else:
                summary.failed.append({"scene": s.name, "algorithm": a.name, "idx": idx, "seed": o.task.seed,
                                       "attempts": n, "error": o.error, **({"reference": True} if reference else {})})
                bar.advance(ok=False, reference=reference)
    finally:
        bar.close()
        if own:
            ex.close()
    summary.references = [r.report() for r in refs]
    summary.seconds = time.perf_counter() - t_start
    return summary


def _previous(row: dict | None, seed: int, what: str, man: Manifest, out: Path,
              resolution: tuple[int, int] | None, verify: bool) -> tuple[bool, str | None]:
    """What an earlier manifest row says of a run: ``(True, None)`` for a done run whose file is
    sound (skipped), ``(False, problem)`` for a done run whose file is missing or damaged (rendered
    again), ``(False, None)`` for one never done. A row of another seed is another study's."""
    if row is None:
        return False, None
    if row["seed"] != seed:
        raise StudyError(f"{man.path}: {what} has seed {row['seed']}, not {seed}; this manifest was not made "
                         "from this study; use another --out")
    if row["status"] != "done":
        return False, None
    problem = _run_problem(out / row["path"], row.get("bytes"), resolution, verify)
    return problem is None, problem


def _run_problem(path: Path, size: int | None, resolution: tuple[int, int] | None, verify: bool) -> str | None:
    problem = _exr_problem(path, size, resolution)
    if problem is None and verify:
        problem = _decode_problem(path)
    return problem


# ---------------------------------------------------------------------------------------------
# references lterror renders itself: [[scene]] reference = { algorithm, spp, runs }


REFERENCES_FOLDER = StudyDir.REFERENCES
REFERENCE_FORMAT = "lterror-reference"
REFERENCE_FORMAT_VERSION = 1


def reference_seed(study_seed: int, n_pairs: int, scene_index: int, idx: int) -> int:
    """The seed of run ``idx`` of the rendered reference of the ``scene_index``-th scene: the
    seed layout's block ``n_pairs + scene_index``, after every pair's, so it is no run's seed."""
    return derive_seed(study_seed, n_pairs + scene_index, idx)


@dataclass
class _Reference:
    """One rendered reference while ``generate`` works on it."""

    index: int
    scene: Any
    algorithm: Any
    spec: Any
    seeds: list[int]
    todo: list[tuple[int, int]] = field(default_factory=list)
    skipped: int = 0
    rendered: int = 0
    mean: str | None = None  # relative to DIR, once written (or found usable)
    written: bool = False

    @property
    def job(self) -> str:
        return f"reference{self.index}"

    def report(self) -> dict[str, Any]:
        return {"scene": self.scene.name, "algorithm": self.algorithm.name, "spp": self.spec.spp,
                "runs": self.spec.runs, "done": self.skipped + self.rendered, "rendered": self.rendered,
                "skipped": self.skipped, "mean": self.mean, "written": self.written}


def _rendered_references(study: Study) -> list[_Reference]:
    n_pairs = len(study.pairs())  # the seed blocks of the pairs (a ladder's rungs share their pair's)
    return [_Reference(index=i, scene=s, algorithm=study.algorithm(s.rendered_reference.algorithm),
                       spec=s.rendered_reference,
                       seeds=[reference_seed(study.seed, n_pairs, i, idx) for idx in range(s.rendered_reference.runs)])
            for i, s in enumerate(study.scenes) if s.rendered_reference is not None]


def _reference_relpath(scene) -> str:
    return f"{REFERENCES_FOLDER}/{reference_files(scene.slug)['mean']}"


def _reference_usable(out: Path, r: _Reference, resolution, *, complete: bool = False) -> bool:
    """Whether the reference's files exist and belong to this reference: its algorithm and spp, seeds
    that are its first runs' (all ``runs`` of them with ``complete``), a sound mean, a variance file
    of the mean's shape. Sets ``r.mean`` when they do."""
    import json

    import numpy as np

    folder = out / REFERENCES_FOLDER
    names = reference_files(r.scene.slug)
    try:
        meta = json.loads((folder / names["meta"]).read_text(encoding="utf-8"))
        n = int(meta["runs"])
        ok = (meta.get("format") == REFERENCE_FORMAT and meta.get("format_version") == REFERENCE_FORMAT_VERSION
              and meta.get("algorithm") == r.algorithm.name and int(meta.get("spp")) == r.spec.spp
              and 2 <= n <= len(r.seeds) and list(meta.get("seeds")) == r.seeds[:n]
              and meta.get("mean") == names["mean"] and meta.get("variance") == names["variance"]
              and meta.get("variance_luminance") == names["variance_luminance"]
              and (n == len(r.seeds) or not complete))
        if ok:
            ok = _exr_problem(folder / names["mean"], None, resolution) is None
        if ok:
            variance = np.load(folder / names["variance"], mmap_mode="r")
            lum = np.load(folder / names["variance_luminance"], mmap_mode="r")
            ok = (variance.ndim == 3 and variance.dtype == lum.dtype == np.float64
                  and lum.shape == variance.shape[:2] == tuple(meta["shape"][:2])
                  and (resolution is None or variance.shape[:2] == (resolution[1], resolution[0])))
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        ok = False
    if ok:
        r.mean = _reference_relpath(r.scene)
    return bool(ok)


def _write_reference(out: Path, man: Manifest, study: Study, r: _Reference, summary: GenerateSummary) -> None:
    """The mean of the reference's runs, the per-pixel variance of that mean and what it is, written
    atomically beside each other, then made the scene's reference in the manifest.

    Accumulated in float64, two passes: ``mean = sum(x) / M``, ``variance = sum((x - mean)**2) /
    (M - 1) / M`` (the unbiased sample variance of the runs, over M: the variance of their mean),
    per channel and for the luminance ``Y`` (:func:`lterror.ensemble.luminance`; the channels'
    noise is correlated, so Y's variance is not a sum of theirs).
    A run that does not decode is turned back into a failed run (rendered again, with its seed,
    by the next ``generate``) and the reference is not written.
    """
    import json

    import numpy as np

    from lterror.ensemble import luminance
    from lterror.errors import InputError
    from lterror.io import read_image, write_exr
    from lterror.io.atomic import atomic_path, atomic_write_text

    s = r.scene
    rows = {row["idx"]: row for row in man.reference_runs(scene=s.name, status="done")}
    rows = [rows.get(idx) for idx in range(r.spec.runs)]
    if any(row is None or row["seed"] != r.seeds[i] for i, row in enumerate(rows)):
        return  # not all done (cannot happen when called), or not this study's: leave it
    m = len(rows)

    def read(row) -> np.ndarray | None:
        try:
            return read_image(out / row["path"]).astype(np.float64)
        except InputError as exc:
            man.forget_reference_run(s.name, row["idx"], reason=f"{row['path']}: does not decode: {exc}")
            summary.failed.append({"scene": s.name, "algorithm": r.algorithm.name, "idx": row["idx"],
                                   "seed": row["seed"], "attempts": row["attempts"], "reference": True,
                                   "error": f"{row['path']} does not decode ({exc}); the next `lterror generate` "
                                            "renders it again with its seed"})
            return None

    total = None
    for row in rows:
        x = read(row)
        if x is None:
            return
        if total is not None and x.shape != total.shape:
            raise StudyError(f"{out / row['path']}: {x.shape[1]}x{x.shape[0]}x{x.shape[2]} pixels, but the "
                             f"reference's first run has {total.shape[1]}x{total.shape[0]}x{total.shape[2]}; "
                             "the renderer does not render a fixed size")
        total = x if total is None else total + x
    mean = total / m
    mean_y = luminance(mean)  # the mean of the runs' luminances (Y is linear)
    squares, squares_y = np.zeros_like(mean), np.zeros_like(mean_y)
    for row in rows:
        x = read(row)
        if x is None:
            return
        squares += (x - mean) ** 2
        squares_y += (luminance(x) - mean_y) ** 2
    variance = squares / (m - 1) / m
    variance_y = squares_y / (m - 1) / m

    folder = out / REFERENCES_FOLDER
    names = reference_files(s.slug)
    versions = sorted({row["renderer_version"] for row in rows if row.get("renderer_version")})
    meta = {
        "format": REFERENCE_FORMAT, "format_version": REFERENCE_FORMAT_VERSION,
        "study": study.name, "scene": s.name, "algorithm": r.algorithm.name, "spp": r.spec.spp, "runs": m,
        "seeds": [int(row["seed"]) for row in rows], "seconds": [row["seconds"] for row in rows],
        "spp_rendered": [row["spp"] for row in rows],
        "run_paths": [row["path"] for row in rows],
        "mean": names["mean"], "variance": names["variance"], "variance_luminance": names["variance_luminance"],
        "variance_of": "the mean: the unbiased sample variance of the runs (divided by runs - 1), divided by runs; "
                       "per channel (variance, H x W x C) and of the luminance Y = 0.212671 R + 0.715160 G + "
                       "0.072169 B (variance_luminance, H x W)",
        "shape": list(mean.shape),
        "renderer": r.algorithm.renderer,
        "renderer_version": versions[0] if len(versions) == 1 else (versions or None),
        "timestamp": now_utc(),
    }
    # the record goes first and comes back last: a kill in between leaves no record claiming that
    # the files are of other runs (a reference without its record is written again on resume)
    man.set_scene_reference(s.name, None)
    (folder / names["meta"]).unlink(missing_ok=True)
    write_exr(folder / names["mean"], mean.astype(np.float32))
    for key, array in (("variance", variance), ("variance_luminance", variance_y)):
        with atomic_path(folder / names[key]) as tmp, open(tmp, "wb") as fh:
            np.save(fh, array)
    atomic_write_text(folder / names["meta"], json.dumps(meta, indent=2) + "\n")  # last: the files are complete
    r.mean = _reference_relpath(s)
    r.written = True
    man.set_scene_reference(s.name, r.mean)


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

    def __init__(self, total: int, done: int, *, enabled: bool, references: tuple[int, int] | None = None):
        self.enabled = enabled
        self.failures = 0
        self.reference_failures = 0
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                   TimeRemainingColumn)

        self.console = Console(stderr=True)
        self.progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("[red]{task.fields[failures]} failed"), TimeElapsedColumn(),
                                 TextColumn("ETA"), TimeRemainingColumn(), console=self.console)
        self.progress.start()
        self.task = self.progress.add_task("runs", total=total, completed=done, failures=0)
        # the references' runs (not runs of any pair) have a bar of their own
        self.reference_task = (None if references is None else
                               self.progress.add_task("reference runs", total=references[0],
                                                      completed=references[1], failures=0))

    def note(self, text: str) -> None:
        if self.enabled:
            self.progress.console.print(text)

    def advance(self, *, ok: bool, retry: bool = False, reference: bool = False) -> None:
        if reference:
            if not ok and not retry:
                self.reference_failures += 1
            if self.enabled and self.reference_task is not None:
                self.progress.update(self.reference_task, advance=1 if ok else 0, failures=self.reference_failures)
            return
        if not ok and not retry:
            self.failures += 1
        if self.enabled:
            self.progress.update(self.task, advance=1 if ok else 0, failures=self.failures)

    def close(self) -> None:
        if self.enabled:
            self.progress.stop()
