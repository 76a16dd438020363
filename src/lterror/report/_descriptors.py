"""Descriptors as the figures read them: :func:`lterror.load` (which refuses damaged, edited or
newer-format files) plus the array sizes the figures rely on."""

from __future__ import annotations

import os

import numpy as np

from lterror.errors import InputError


def load_for_figures(path: str | os.PathLike):
    """:func:`lterror.load`, then :func:`check_usable`."""
    from lterror.descriptor import load

    d = load(path)
    check_usable(d, path)
    return d


def check_usable(d, path: str | os.PathLike) -> None:
    """Refuse a descriptor whose arrays the figures cannot use (empty, or of sizes that do not fit
    together): one message naming the file, not a traceback from inside a plot."""
    n, bins, sd = int(d.n), np.size(d.frequency), np.shape(d.sdpp)
    runs = d.runs or []
    checks = [
        (n >= 2 and np.shape(d.mse_per_run) == (n,), f"n = {n} with {np.size(d.mse_per_run)} per-run MSEs"),
        (not runs or len(runs) == n, f"{len(runs)} runs listed for n = {n}"),
        (np.ndim(d.frequency) == 1 and bins > 0 and np.shape(d.ese_mean) == (bins,)
         and np.shape(d.ese_bands) == (6, bins),
         f"frequency {np.shape(d.frequency)}, ese_mean {np.shape(d.ese_mean)}, ese_bands {np.shape(d.ese_bands)}"),
        (getattr(d, "ese_mean_ci95", None) is None or np.shape(d.ese_mean_ci95) == (2, bins),
         f"ese_mean_ci95 {np.shape(getattr(d, 'ese_mean_ci95', None))} for {bins} bins"),
        (len(sd) == 2 and 0 not in sd and np.shape(d.covariance) == sd,
         f"sdpp {sd}, covariance {np.shape(d.covariance)}"),
        (np.ndim(d.mean_image) == 3 and 0 not in np.shape(d.mean_image), f"mean_image {np.shape(d.mean_image)}"),
        (all(isinstance(r, dict) and isinstance(r.get("path"), str)
             and all(isinstance(r.get(k), (int, float)) for k in ("spp", "seconds")) for r in runs),
         "runs without path, spp or seconds"),
        (isinstance(d.reference, str) and d.reference != "", f"reference {d.reference!r} (a path or \"mean\")"),
    ]
    problems = [what for ok, what in checks if not ok]
    if problems:
        raise InputError(f"{path}: descriptor cannot be shown ({'; '.join(problems)}); write it again with "
                         "`lterror analyze`")


def descriptor_paths(paths) -> list:
    """The descriptor files among ``paths``: a file as given, a folder's ``*.json`` (recursively,
    sorted; channel descriptors ``NAME-R/G/B`` left out, the Y descriptor holds them), a study
    folder's ``descriptors/``."""
    from pathlib import Path

    from lterror.studydir import StudyDir

    out = []
    for p in map(Path, paths):
        if p.is_dir():
            folder = StudyDir(p).descriptors if StudyDir(p).descriptors.is_dir() else p
            found = sorted(q for q in folder.rglob("*.json")
                           if not q.name.startswith(".") and not q.stem.endswith(("-R", "-G", "-B")))
            if not found:
                raise InputError(f"{p}: no descriptors (NAME.json) in this folder; run `lterror analyze` first")
            out += found
        else:
            out.append(p)
    return out
