"""What an analysis accepts: runs as files, folders or arrays; each run counted once; references."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from lterror.errors import InputError
from lterror.io.images import read_image
from lterror.io.runsets import Run, find_runs


def as_runs(runs, *, reference, spp, seconds) -> list[Run]:
    if isinstance(runs, (list, tuple)) and runs and all(isinstance(r, Run) for r in runs):
        return list(runs)
    if isinstance(runs, np.ndarray) or (isinstance(runs, (list, tuple)) and runs
                                        and all(isinstance(r, np.ndarray) for r in runs)):
        return _array_runs(runs, spp=spp, seconds=seconds)
    exclude = [reference] if isinstance(reference, (str, os.PathLike)) else []
    return find_runs(runs, exclude=exclude, spp=spp, seconds=seconds)


def check_folder(folder, option: str, *, create: bool) -> None:
    """Refuse an ``out``/``cache_dir`` that cannot be a folder before any work is done."""
    if folder is None:
        return
    p = Path(folder)
    flag = "--" + option.replace("_", "-")
    if p.exists() and not p.is_dir():
        raise InputError(f"{p}: {flag} is a file, not a folder; give a folder")
    if not create and not p.is_dir():
        raise InputError(f"{p}: {flag} folder does not exist; create it or give an existing folder")


def _file_identity(path: Path):
    """(device, inode) of a file, so that a symlink or a second path to it is the same run."""
    try:
        st = path.stat()
    except OSError:
        return None  # the read reports it
    return (st.st_dev, st.st_ino)


def refuse_repeated_runs(runs: Sequence[Run]) -> None:
    """Refuse an ensemble that holds one file twice (same path, a link to it) or one seed twice.

    The method's premise is N *independent* runs: a run counted twice lowers the mse and narrows
    every interval without a word (``analyze r.exr r.exr`` gives mse = 0).
    """
    seen_files: dict[Any, Run] = {}
    seen_seeds: dict[int, Run] = {}
    for run in runs:
        if run.array is None:
            key = _file_identity(Path(run.path))
            if key is not None:
                if key in seen_files:
                    first = seen_files[key]
                    same = ("the same path" if os.path.abspath(first.path) == os.path.abspath(run.path)
                            else "the same file (a link or a second path to it)")
                    raise InputError(f"{run.path}: {same} as {first.path} is given twice; each run may be "
                                     "counted once (the method needs N independent runs): remove one")
                seen_files[key] = run
        if run.seed is not None:
            if run.seed in seen_seeds:
                raise InputError(f"{run.path}: has seed {run.seed}, as {seen_seeds[run.seed].path} does; two "
                                 "runs with one seed are the same run, not independent ones. Render it again "
                                 "with its own seed, or correct the manifest")
            seen_seeds[run.seed] = run


def refuse_identical_runs(runs: Sequence[Run], sums: dict[int, float]) -> None:
    """Refuse two runs whose decoded pixels are identical (a copied file, a renderer ignoring its seed).

    Only runs whose luminance sums tie (to 1e-12 relative) are compared, by decoding both again:
    independent runs essentially never tie, so this costs nothing in the normal case.
    """
    order = sorted(sums, key=lambda i: sums[i])
    groups, group = [], order[:1]
    for a, b in zip(order, order[1:]):
        sa, sb = sums[a], sums[b]
        if abs(sa - sb) <= 1e-12 * max(abs(sa), abs(sb)):
            group.append(b)
        else:
            groups.append(group)
            group = [b]
    groups.append(group)
    for group in (g for g in groups if len(g) > 1):
        seen: dict[bytes, int] = {}
        for i in sorted(group):
            pixels = np.ascontiguousarray(runs[i].read())
            key = hashlib.sha256(pixels.tobytes()).digest() + repr(pixels.shape).encode()
            if key in seen:
                raise InputError(f"{runs[i].path}: holds the same image as {runs[seen[key]].path}; the same "
                                 "run is counted twice, or the renderer ignored its seed. Remove the copy, or "
                                 "check that each run is rendered with its own seed")
            seen[key] = i


def _pixel_dtype(a: np.ndarray):
    """float32 or float64 as given (float64 keeps its precision to the descriptor); others float64."""
    return a.dtype if a.dtype in (np.float32, np.float64) else np.float64


def _array_runs(arrays, *, spp, seconds) -> list[Run]:
    """Runs given as arrays: ``(N, H, W)``, ``(N, H, W, C)`` or a list of ``(H, W[, C])`` arrays."""
    if spp is None or seconds is None:
        raise InputError("runs given as arrays need spp= and seconds= (a number for all runs or one per run)")
    n = len(arrays)
    spps = np.broadcast_to(np.asarray(spp, dtype=np.float64), (n,))
    secs = np.broadcast_to(np.asarray(seconds, dtype=np.float64), (n,))
    runs = []
    for i, a in enumerate(arrays):
        a = np.asarray(a)
        if a.ndim == 2:
            a = a[..., None]
        if a.ndim != 3 or a.shape[2] not in (1, 3):
            raise InputError(f"run {i}: array of shape {a.shape}; expected (H, W), (H, W, 1) or (H, W, 3)")
        if not (spps[i] > 0 and secs[i] > 0):
            raise InputError(f"run {i}: spp and seconds must be positive, got {spps[i]:g} and {secs[i]:g}")
        runs.append(Run(Path(f"<array {i}>"), float(spps[i]), float(secs[i]), None,
                        array=np.ascontiguousarray(a, dtype=_pixel_dtype(a))))
    return runs


def reference_pixels(reference) -> np.ndarray:
    if isinstance(reference, np.ndarray):
        ref = reference if reference.ndim == 3 else reference[..., None]
        ref = ref.astype(_pixel_dtype(ref), copy=False)
        where = "reference array"
    else:
        ref = read_image(reference)
        where = str(reference)
    bad = int(np.count_nonzero(~np.isfinite(ref).all(axis=2)))
    if bad:
        raise InputError(f"{where}: {bad} pixels of the reference are NaN or Inf; a reference must be finite "
                         "everywhere (render it again, or analyse without --reference)")
    return ref


def reference_name(reference) -> str:
    if reference is None:
        return "mean"
    return "<array>" if isinstance(reference, np.ndarray) else str(reference)
