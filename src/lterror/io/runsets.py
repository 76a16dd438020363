"""Finding the runs of an ensemble and their metadata (sample budget, render seconds, seed).

Runs are taken in path order. Each run's ``spp`` and ``seconds`` come from any of these sources;
where two give a value for the same run they must agree:

1. a study manifest (``manifest.sqlite``, written by ``lterror generate``) in the run's folder or a
   parent folder;
2. a run-set manifest beside the runs: ``manifest.csv`` (header ``path,spp,seconds[,seed]``) or
   ``manifest.jsonl`` (one object per line with the same keys); ``path`` is relative to the
   manifest's folder (or absolute);
3. the authors' file-name convention anywhere in the path: ``_sampleBudget_<int>`` and
   ``_timeBudget_<seconds>`` (``..._timeBudget_2.07.exr`` is fine);
4. ``spp=`` / ``seconds=`` given for all runs (``--spp`` / ``--seconds``).

Missing metadata is an error that says how to supply it; there is never a silent default.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

from lterror.errors import InputError
from lterror.io.images import EIGHT_BIT_SUFFIXES, SUPPORTED_SUFFIXES

SAMPLE_BUDGET_RE = re.compile(r"_sampleBudget_(\d+)")
TIME_BUDGET_RE = re.compile(r"_timeBudget_(\d+\.?\d*)")
RUNSET_MANIFESTS = ("manifest.csv", "manifest.jsonl")

HOW_TO_SUPPLY = (
    "supply it with a manifest.csv beside the runs (header: path,spp,seconds,seed), the file-name "
    "convention _sampleBudget_<int>_timeBudget_<seconds>, or --spp/--seconds for all runs"
)


@dataclass(frozen=True)
class Run:
    """One short rendering of the ensemble."""

    path: Path
    spp: float
    seconds: float
    seed: int | None = None
    #: in-memory pixels (the Python API accepts arrays); None for a file
    array: object = field(default=None, compare=False, repr=False)

    def read(self):
        """The run's pixels, float32 (or float64 as given) ``(H, W, C)``."""
        if self.array is not None:
            return self.array
        from lterror.io.images import read_image

        return read_image(self.path)

    def as_dict(self) -> dict:
        spp = int(self.spp) if float(self.spp).is_integer() else float(self.spp)
        return {"path": str(self.path), "spp": spp, "seconds": float(self.seconds), "seed": self.seed}


def collect_run_paths(inputs: str | os.PathLike | Sequence[str | os.PathLike], *,
                      exclude: Iterable[str | os.PathLike] = (), resolver: "_Resolver | None" = None) -> list[Path]:
    """The run images named by ``inputs`` (files, or folders whose images are taken), in path order.
    ``resolver`` (internal) keeps the resolved paths for :func:`resolve_runs` (:func:`find_runs`)."""
    if isinstance(inputs, (str, os.PathLike)):
        inputs = [inputs]
    resolve = resolver or _Resolver()
    excluded = {resolve(Path(p)) for p in exclude}
    paths: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            # scandir's entries know their type without a stat per file (4000 runs: 0.1 s less)
            with os.scandir(p) as entries:
                chosen = [e for e in entries if not e.name.startswith(".")
                          and os.path.splitext(e.name)[1].lower() in SUPPORTED_SUFFIXES and e.is_file()]
            found = [resolve.entry(p, e) for e in chosen]
            if not found:
                eight = [q.name for q in p.iterdir() if q.suffix.lower() in EIGHT_BIT_SUFFIXES]
                subdirs = sorted(q.name for q in p.iterdir() if q.is_dir())
                hint = ""
                if eight:
                    hint = (f"; it holds 8-bit images ({eight[0]}, ...), which cannot be analysed: "
                            "use the renderer's linear EXR/PFM/HDR output")
                elif subdirs:
                    hint = f"; did you mean one of its subfolders ({', '.join(subdirs[:5])})?"
                raise InputError(f"{p}: no run images in this folder (looked for "
                                 f"{', '.join(SUPPORTED_SUFFIXES)}){hint}")
            paths.extend(found)
        elif p.exists():
            paths.append(p)
        else:
            raise InputError(f"{p}: no such file or folder")
    paths = [q for q in paths if resolve(q) not in excluded]
    return sorted(paths, key=lambda q: str(q))


class _Resolver:
    """``Path.resolve()`` of many files in few folders: each folder is resolved once, and a file
    itself only if it is a symbolic link (one lstat instead of one per path component; 1600
    resolves took 30 ms of a 400-run analysis)."""

    def __init__(self):
        self.folders: dict[Path, Path] = {}
        self.files: dict[str, Path] = {}  # each path resolved once, however often it is asked for

    def folder(self, folder: Path) -> Path:
        real = self.folders.get(folder)
        if real is None:
            real = self.folders[folder] = folder.resolve()
        return real

    def entry(self, folder: Path, entry: os.DirEntry) -> Path:
        """``folder / entry.name``, its resolved path kept from what the entry knows (a plain
        file's needs no lstat)."""
        path = folder / entry.name
        if not entry.is_symlink():
            self.files.setdefault(str(path), self.folder(folder) / entry.name)
        return path

    def __call__(self, path: Path) -> Path:
        key = str(path)
        real = self.files.get(key)
        if real is None:
            if path.name in ("", ".", "..") or path.is_symlink():
                real = path.resolve()
            else:
                real = self.folder(path.parent) / path.name
            self.files[key] = real
        return real


def _read_runset_manifest(folder: Path, resolve: _Resolver | None = None) -> dict[Path, dict]:
    """Rows of a manifest.csv / manifest.jsonl in ``folder``, keyed by resolved path."""
    resolve = resolve or _Resolver()
    rows: dict[Path, dict] = {}
    for fname in RUNSET_MANIFESTS:
        mpath = folder / fname
        if not mpath.is_file():
            continue
        columns = None
        try:
            if fname.endswith(".csv"):
                with open(mpath, newline="") as fh:
                    reader = csv.DictReader(fh)
                    records = list(reader)
                    columns = [c.strip() for c in reader.fieldnames or [] if c is not None]
            else:
                records = [json.loads(line) for line in mpath.read_text().splitlines() if line.strip()]
        except (OSError, ValueError, csv.Error) as exc:
            raise InputError(f"{mpath}: cannot read run manifest ({exc})") from None
        # a header without 'path' (or none) gives no rows, and the runs' missing spp would then be
        # blamed on a manifest that is there
        if columns is not None and "path" not in columns:
            found = f"its first line is {','.join(columns)!r}" if columns else "it is empty"
            raise InputError(f"{mpath}: not a run manifest ({found}); its first line must name the columns "
                             "path,spp,seconds[,seed], then one row per run")
        for i, rec in enumerate(records, start=1):
            if "path" not in rec:
                raise InputError(f"{mpath}: row {i} has no 'path'; columns are path,spp,seconds,seed")
            target = Path(rec["path"])
            target = resolve(target if target.is_absolute() else folder / target)
            entry = {"source": str(mpath)}
            for key, conv in (("spp", float), ("seconds", float), ("seed", int)):
                val = rec.get(key)
                if val not in (None, ""):
                    try:
                        entry[key] = conv(val)
                    except (TypeError, ValueError):
                        raise InputError(f"{mpath}: row {i}: {key} = {val!r} is not a number") from None
            rows[target] = entry
    return rows


def _study_rows(folder: Path, resolve: _Resolver | None = None) -> dict[Path, dict]:
    """Done runs of the study manifest above ``folder``, keyed by resolved path."""
    from lterror.studydir import StudyDir

    study = StudyDir.containing(folder)
    if study is None:  # a plain folder of runs: the manifest's module (sqlite3, socket) is not needed
        return {}
    try:
        from lterror.manifest import Manifest
    except ImportError:  # generation not installed in this build
        return {}
    mpath = study.manifest_path
    root = Path(mpath).parent
    resolve = resolve or _Resolver()
    rows = {}
    for rec in Manifest(mpath).runs(status="done"):
        target = resolve(root / rec["path"])
        rows[target] = {"source": str(mpath), "spp": float(rec["spp"]), "seconds": float(rec["seconds"]),
                        "seed": None if rec.get("seed") is None else int(rec["seed"])}
    return rows


def find_runs(inputs: str | os.PathLike | Sequence[str | os.PathLike], *,
              exclude: Iterable[str | os.PathLike] = (), spp: float | None = None,
              seconds: float | None = None) -> list[Run]:
    """:func:`collect_run_paths` then :func:`resolve_runs`, each path resolved once for both."""
    resolver = _Resolver()
    return resolve_runs(collect_run_paths(inputs, exclude=exclude, resolver=resolver), spp=spp, seconds=seconds,
                        resolver=resolver)


def resolve_runs(paths: Sequence[Path], *, spp: float | None = None, seconds: float | None = None,
                 resolver: "_Resolver | None" = None) -> list[Run]:
    """Attach ``spp``, ``seconds`` and ``seed`` to each run path from the available sources
    (``resolver``, internal: the one :func:`collect_run_paths` filled, :func:`find_runs`)."""
    folders: dict[Path, tuple[dict, dict]] = {}
    resolve = resolver or _Resolver()
    runs = []
    missing: dict[str, list[Path]] = {"spp": [], "seconds": []}
    for p in paths:
        folder = resolve.folder(p.parent)
        if folder not in folders:
            folders[folder] = (_study_rows(folder, resolve), _read_runset_manifest(folder, resolve))
        study, local = folders[folder]
        key = resolve(p)
        sources: list[tuple[str, dict]] = []
        for rows in (study, local):
            if key in rows:
                sources.append((rows[key]["source"], rows[key]))
        from_name = {}
        text = str(p)
        if m := SAMPLE_BUDGET_RE.findall(text):
            from_name["spp"] = float(m[-1])
        if m := TIME_BUDGET_RE.findall(text):
            from_name["seconds"] = float(m[-1])
        if from_name:
            sources.append(("its file name", from_name))
        given = {k: v for k, v in (("spp", spp), ("seconds", seconds)) if v is not None}
        if given:
            sources.append(("--spp/--seconds", given))
        values = {}
        for key in ("spp", "seconds", "seed"):
            found = [(src, rec[key]) for src, rec in sources if rec.get(key) is not None]
            if not found:
                continue
            src0, v0 = found[0]
            for src, v in found[1:]:
                same = v == v0 if key == "seed" else math.isclose(v, v0, rel_tol=1e-6)
                if not same:
                    raise InputError(f"{p}: {key} is {v0:g} according to {src0} but {v:g} according to "
                                     f"{src}; remove or correct one of them")
            values[key] = v0
        for key in ("spp", "seconds"):
            if key not in values:
                missing[key].append(p)
            elif not (values[key] > 0 and math.isfinite(values[key])):
                raise InputError(f"{p}: {key} must be a positive number, got {values[key]:g}")
        if "spp" in values and "seconds" in values:
            runs.append(Run(p, values["spp"], values["seconds"], values.get("seed")))
    for key, what in (("spp", "sample budget (spp)"), ("seconds", "render time (seconds)")):
        if missing[key]:
            bad = missing[key]
            raise InputError(f"{bad[0]}: no {what} for this run"
                             f"{f' and {len(bad) - 1} others' if len(bad) > 1 else ''}; "
                             f"{_why_missing(bad[0], key, folders[resolve.folder(bad[0].parent)][1], resolve)}")
    return runs


def _why_missing(path: Path, key: str, local: dict[Path, dict], resolve: "_Resolver") -> str:
    """The remedy for a run without ``key``: where a run-set manifest is beside it, what that
    manifest lacks (a row for the run, or the value in its row); else the ways to supply it."""
    manifests = [path.parent / f for f in RUNSET_MANIFESTS if (path.parent / f).is_file()]
    if not manifests:
        return HOW_TO_SUPPLY
    row = local.get(resolve(path))
    if row is not None:
        return (f"its row in {row['source']} has no {key}: fill in the {key} column, or pass --{key} for all "
                "runs")
    named = sorted(local)
    example = f" (its rows name files such as {named[0].name})" if named else " (it has no rows)"
    return (f"{manifests[0]} has no row for it{example}: add one row per run with its path relative to "
            f"that folder ({path.name}), or pass --spp/--seconds for all runs")


def write_runset_manifest(folder: str | os.PathLike, runs: Sequence[Run]) -> Path:
    """Write ``manifest.csv`` for ``runs`` (paths relative to ``folder``), atomically."""
    import io

    from lterror.io.atomic import atomic_write_text

    folder = Path(folder)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["path", "spp", "seconds", "seed"])
    for r in runs:
        d = r.as_dict()
        rel = os.path.relpath(Path(r.path).resolve(), folder.resolve())
        w.writerow([Path(rel).as_posix(), d["spp"], repr(d["seconds"]), "" if r.seed is None else r.seed])
    target = folder / "manifest.csv"
    atomic_write_text(target, buf.getvalue())
    return target
