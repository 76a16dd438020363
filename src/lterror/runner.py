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
parent marks the row ``done`` only after the file exists. On resume, leftover temporary files are
swept, ``done`` rows whose file is missing are rendered again, and only unfinished indices are
rendered, each with its own seed. A failed render is recorded as ``failed`` with its error and
retried with the *same* seed up to ``retries`` times (a new seed would silently drop exactly the
bad runs the method exists to show); remaining failures are reported at the end while the other
runs go on, and a later ``generate`` tries them again. A changed study file is refused on resume,
except a larger ``runs``. One ``generate`` at a time per DIR (a lock file).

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
import functools
import hashlib
import math
import os
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from lterror.errors import RenderError, StudyError
from lterror.executors import Executor, Job, LocalExecutor, Outcome, Task, default_workers
from lterror.manifest import Manifest
from lterror.study import MAX_PAIRS, MAX_RUNS, Study, load_study

__all__ = ["GenerateSummary", "derive_seed", "generate", "run_filename", "calibrate"]

_RUN_BITS = 20
_SEED_BITS = 31
_CALIBRATION_TOLERANCE = 0.10
_MAX_CALIBRATION_MEASUREMENTS = 14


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
    ``measurements``).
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


@contextlib.contextmanager
def _lock(out: Path) -> Iterator[None]:
    import fcntl

    out.mkdir(parents=True, exist_ok=True)
    path = out / ".lterror.lock"
    fh = open(path, "a+")
    try:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            pid = fh.read().strip() or "?"
            raise StudyError(f"{out}: another `lterror generate` (pid {pid}) is writing this study; wait for "
                             "it or choose another --out") from None
        fh.seek(0)
        fh.truncate()
        fh.write(str(os.getpid()))
        fh.flush()
        yield
    finally:
        fh.close()  # closing releases the lock (so does any death of the process)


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
             progress: bool = True, executor: Executor | None = None) -> GenerateSummary:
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

    Returns
    -------
    GenerateSummary
        Check ``summary.ok``; ``summary.failed`` lists runs that failed after all retries.

    Raises
    ------
    StudyError
        The study is invalid, or ``out`` holds a different study, or another generate is using it.
    RenderError
        Budget calibration failed (the renderer cannot render this scene at all).
    """
    t_start = time.perf_counter()
    if not isinstance(study, Study):
        study = load_study(study)
    out = Path(out).resolve()
    with _lock(out):
        man = Manifest(out, create=True)
        try:
            return _generate(study, out, man, workers, progress, executor, t_start)
        finally:
            man.close()


def _generate(study: Study, out: Path, man: Manifest, workers: int | None, progress: bool,
              executor: Executor | None, t_start: float) -> GenerateSummary:
    from lterror.io.atomic import sweep_partials

    _check_resume(man, study)
    pairs = study.pairs()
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
                if (out / r["path"]).is_file():
                    skipped += 1
                    continue
                man.forget_run(s.name, a.name, idx)
            left.append((idx, seed))
        if left:
            todo[pos] = left
    total = study.runs * len(pairs)
    n_todo = sum(len(v) for v in todo.values())
    summary = GenerateSummary(out=out, study=study.name, total=total, done=skipped, rendered=0,
                              skipped=skipped, swept=swept)
    if not n_todo:
        summary.calibrations = [_cached_calibration(man, s, a) for s, a in pairs if a.target_seconds]
        summary.seconds = time.perf_counter() - t_start
        return summary

    k = workers if workers is not None else default_workers(study.threads)
    if k < 1:
        raise StudyError(f"--workers {k}: give at least 1 worker")
    own = executor is None
    ex = executor if executor is not None else LocalExecutor(min(k, n_todo))
    summary.workers = ex.n_workers
    bar = _Progress(total, skipped, enabled=progress)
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
            if o.ok and not path.is_file():  # the row is done only once the file exists
                o.ok, o.error = False, f"the worker reported success but {rel} does not exist"
            if o.ok:
                man.record_run(status="done", spp=o.spp, seconds=o.seconds, threads=o.threads,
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
