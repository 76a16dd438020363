"""``generate`` itself: a study's runs scheduled on an executor, recorded in the manifest, resumed.

The seeds are :mod:`lterror.runner.seeds`', the checks of a study folder and of its done runs
:mod:`lterror.runner.checks`', the rendered references :mod:`lterror.runner.references`' and the
budget calibration :mod:`lterror.runner.calibration`'s; :mod:`lterror.runner` says how they fit.
"""

from __future__ import annotations

import errno
import functools
import os
import time
from pathlib import Path

from lterror.errors import StudyError
from lterror.executors import Executor, Job, LocalExecutor, Task, default_workers
from lterror.manifest import Manifest
from lterror.runner.calibration import _cached_calibration, calibrate
from lterror.runner.checks import _lock, _refuse_links, _remedy, _run_problem
from lterror.runner.references import (REFERENCES_FOLDER, _reference_relpath, _reference_usable, _rendered_references,
                                       _write_reference)
from lterror.runner.seeds import run_filename, run_seed
from lterror.runner.summary import GenerateSummary, _damage_note
from lterror.study import MAX_WORKERS, Study, load_study, reference_options

__all__ = ["generate"]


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
