"""The streaming analysis: many short runs in, one descriptor out (METHOD.md sections 3 and 4).

Each run is decoded exactly once. With a reference the analysis is a single pass. Without one, the
reference is the mean of the runs, which is only known after all runs have been seen: pass 1
decodes every run, adds it to the mean and stores its float64 analysis-region planes (lossless) in
a memory-mapped temporary cache; pass 2 computes the errors from the cache. Both passes run in a
thread pool (decoding, FFTs and numpy release the GIL), each thread with its own mergeable partial
state (:mod:`lterror.ensemble`), merged at the end. Memory is independent of the number of runs
except for the per-run MSEs and radial spectra.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from lterror.descriptor import Descriptor
from lterror.ensemble import RELATIVE_EPSILON, ErrorAccumulator, ErrorContext, MeanAccumulator, luminance, plane
from lterror.errors import InputError
from lterror.io.images import read_image
from lterror.io.runsets import Run, collect_run_paths, resolve_runs
from lterror.region import REGION_MODES, Region
from lterror.spectrum import annular_operator, radial_operator

REGIONS = REGION_MODES
#: groups of runs for the jackknife interval of bias2 (run index mod 10)
BIAS_GROUPS = 10
CHANNELS = ("y", "rgb")


def bootstrap_mse_interval(m: np.ndarray, *, confidence: float = 0.95, resamples: int = 4000,
                           seed: int = 0) -> tuple[float, float]:
    """Interval for the mean of the ``m_n``: :func:`lterror.stats.mean_interval` (bootstrap-t).

    Resampling is over runs with a fixed seed, so the interval is reproducible. Its coverage is
    measured in ``benchmarks/coverage.py`` (docs/statistics.md).
    """
    from lterror.stats import mean_interval

    return mean_interval(m, confidence=confidence, resamples=resamples, seed=seed)


@dataclass
class _Partial:
    """One thread's share of a pass, with its reusable decoding buffers."""

    mean: MeanAccumulator
    errors: dict[str, ErrorAccumulator] = field(default_factory=dict)
    nonfinite: dict[int, int] = field(default_factory=dict)
    #: luminance sum of each run: equal sums are the candidates for one image counted twice
    sums: dict[int, float] = field(default_factory=dict)
    _buffers: tuple | None = None

    def buffers(self, shape: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
        """float64 pixels ``(H, W, C)`` and luminance ``(H, W)``, allocated once per thread."""
        if self._buffers is None:
            self._buffers = (np.empty(shape), np.empty(shape[:2]))
        return self._buffers


class _Cache:
    """Temporary file with one slot of float64 region planes per run.

    The file's blocks are allocated up front; slots are written with ``pwrite`` (no mapping, so no
    page faults in this process) and read back memory-mapped one slot at a time, so resident memory
    does not grow with N.
    """

    def __init__(self, n: int, shape: tuple[int, ...], directory: str | None):
        self.shape = shape
        self.slot_bytes = int(np.prod(shape)) * 8
        self.fd, self.path = tempfile.mkstemp(prefix="lterror-cache-", suffix=".f64", dir=directory)
        try:
            # allocate the file's blocks up front: ext4 then writes 10x faster than into a sparse
            # file (measured), and a full disk is reported now rather than half-way through
            os.posix_fallocate(self.fd, 0, self.slot_bytes * n)
        except OSError as exc:
            self.close()
            raise InputError(f"cannot create the analysis cache in {directory or tempfile.gettempdir()} "
                             f"({exc}); free disk space or pass cache_dir= / --cache-dir") from None

    def write(self, index: int, planes: Sequence[np.ndarray]) -> None:
        offset = index * self.slot_bytes
        for p in planes:
            data = np.ascontiguousarray(p, dtype=np.float64)
            written = os.pwrite(self.fd, data, offset)
            if written != data.nbytes:
                raise InputError(f"{self.path}: short write to the analysis cache (disk full?); "
                                 "free disk space or pass --cache-dir")
            offset += data.nbytes

    def read(self, index: int) -> np.memmap:
        return np.memmap(self.path, dtype=np.float64, mode="r", offset=index * self.slot_bytes,
                         shape=self.shape)

    def close(self):
        with contextlib.suppress(OSError):
            os.close(self.fd)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)


def _progress(enabled: bool):
    if not enabled:
        return contextlib.nullcontext(None)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeRemainingColumn(), transient=True)


def _run_striped(n_items: int, workers: int, work: Callable[[int, int], None]) -> None:
    """Call ``work(worker, item)`` for every item, items striped over ``workers`` threads."""
    def stripe(k: int):
        for item in range(k, n_items, workers):
            work(k, item)

    if workers == 1:
        stripe(0)
        return
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="lterror") as pool:
        for fut in [pool.submit(stripe, k) for k in range(workers)]:
            fut.result()


def analyze(
    runs: str | os.PathLike | Sequence[str | os.PathLike] | Sequence[Run],
    *,
    reference: str | os.PathLike | None = None,
    relative: bool = False,
    region: str = "center",
    channels: str = "y",
    spp: float | None = None,
    seconds: float | None = None,
    name: str | None = None,
    out: str | os.PathLike | None = None,
    drop_nonfinite_runs: bool = False,
    workers: int | None = None,
    progress: bool = False,
    cache_dir: str | os.PathLike | None = None,
    scene: str | None = None,
    algorithm: str | None = None,
    source: str | None = None,
) -> Descriptor:
    """Compute the error descriptor of an ensemble of short, independent runs.

    Implements METHOD.md section 3 (Celarek et al. 2019). With luminance ``Y`` and reference
    ``Y_ref`` (``luminance(reference)``, or ``luminance(mean_n I_n)`` without one), the error image
    of run ``n`` normalised to one second of rendering is

    ``E_n = (Y_n - Y_ref) * sqrt(tau * spp_n)``,  ``tau = mean_n (t_n / spp_n)``

    (divided by ``Y_ref + 0.001`` with ``relative=True``). Then ``m_n = mean_pixels E_n**2``,
    ``mse = mean_n m_n``, ``SDpp = sqrt(mean_n E_n**2)``, the covariance image
    ``C = 1/(N-1) sum_n (E_n**2 - V) mean_pixels(E_n**2 - V)``, and the error spectrum ensemble: the
    radial averages of ``|FFT2(E_n)|**2``, grouped by the rank of ``m_n`` into the percentile bands
    0-10, 10-20, 20-50, 50-80, 80-90, 90-100 %.

    Parameters
    ----------
    runs : path, sequence of paths, or sequence of :class:`lterror.io.runsets.Run`
        A folder of runs or the run files (taken in path order), or runs with their metadata.
    reference : path, optional
        Reference image of the same size; without one the mean of the runs is the reference.
    relative : bool
        Relative error ``E / (Y_ref + 0.001)`` instead of absolute error.
    region : {"center", "full"}
        ``"center"`` (the authors' centred power-of-two square, radial average by bilinear sampling)
        or ``"full"`` (the whole frame, any size, annular bins; see :func:`lterror.spectrum.annular_operator`).
    channels : {"y", "rgb"}
        ``"rgb"`` adds one descriptor per colour channel (``descriptor.channels``).
    spp, seconds : float, optional
        Sample budget and render seconds of every run, where no manifest or file name gives them.
    name : str, optional
        The algorithm's name in the label; default: the runs' folder name.
    out : path, optional
        Folder to save ``NAME.npz`` and ``NAME.json`` in.
    drop_nonfinite_runs : bool
        Exclude runs with NaN or Inf pixels (listed in ``dropped_runs``) instead of failing.
    workers : int, optional
        Threads for decoding and FFTs (default: the number of cores).
    progress : bool
        Show a progress bar.
    cache_dir : path, optional
        Folder for the temporary memory-mapped cache of reference-less mode.

    Returns
    -------
    Descriptor

    Raises
    ------
    InputError
        Fewer than two runs, unreadable or mismatched images, non-finite pixels, missing metadata,
        a reference of the wrong size, or unknown options; the message names the file and the remedy.
    """
    if region not in REGIONS:
        raise InputError(f"region = {region!r} is not known; allowed values: {', '.join(REGIONS)}")
    channels = str(channels).lower()
    if channels not in CHANNELS:
        raise InputError(f"channels = {channels!r} is not known; allowed values: {', '.join(CHANNELS)}")
    workers = max(1, int(workers or os.cpu_count() or 1))
    _check_folder(out, "out", create=True)
    _check_folder(cache_dir, "cache_dir", create=False)

    run_list = _as_runs(runs, reference=reference, spp=spp, seconds=seconds)
    refuse_repeated_runs(run_list)
    if len(run_list) < 2:
        where = run_list[0].path if run_list else runs
        raise InputError(f"{where}: only {len(run_list)} run; the method needs N >= 2 independent runs "
                         "with different seeds (typically 50 or more)")
    if name is None:
        name = run_list[0].path.parent.name or "runs"

    first = run_list[0].read()
    height, width, n_channels = first.shape
    if min(height, width) < 2:
        raise InputError(f"{run_list[0].path}: image of {height}x{width} pixels is smaller than 2x2")
    reg = Region.of(height, width, region)
    planes = ["Y"] + (["R", "G", "B"] if channels == "rgb" else [])
    if channels == "rgb" and n_channels != 3:
        raise InputError(f"{run_list[0].path}: channels='rgb' needs RGB runs, this one has 1 channel")
    rows, cols = reg.rows, reg.cols
    operator = radial_operator(reg.height) if reg.mode == "center" else annular_operator(reg.height, reg.width)

    ref_planes = None
    if reference is not None:
        ref_img = _reference_pixels(reference)
        if ref_img.shape[:2] != (height, width):
            raise InputError(f"{reference}: reference is {ref_img.shape[1]}x{ref_img.shape[0]} pixels but the "
                             f"runs are {width}x{height}; use the reference rendered at the runs' resolution")
        if channels == "rgb" and ref_img.shape[2] != 3:
            raise InputError(f"{reference}: channels='rgb' needs an RGB reference")
        ref_planes = {ch: plane(ref_img[rows, cols], ch) for ch in planes}
    ref_noise = None if reference is None else reference_noise(reference, (height, width), planes, (rows, cols))

    n = len(run_list)
    cache = None if ref_planes is not None else _Cache(n, (len(planes), reg.height, reg.width),
                                                         None if cache_dir is None else str(cache_dir))
    lock = threading.Lock()
    try:
        with _progress(progress) as bar:
            task = bar.add_task("decoding", total=n) if bar else None

            def advance():
                if bar is not None:
                    with lock:
                        bar.advance(task)

            partials = [_Partial(MeanAccumulator((height, width, n_channels))) for _ in range(workers)]

            def start_errors(refs) -> dict:
                """Error contexts from the reference planes, one accumulator set per partial."""
                ctx = {ch: ErrorContext(refs[ch], relative, operator) for ch in planes}
                groups = BIAS_GROUPS if reference is not None else 0
                for part in partials:
                    part.errors = {ch: ErrorAccumulator(ctx[ch], groups=groups, curves=ch == "Y") for ch in planes}
                return ctx

            def merge_errors() -> None:
                for part in partials[1:]:
                    for ch, acc in partials[0].errors.items():
                        acc.merge(part.errors[ch])

            contexts = None if ref_planes is None else start_errors(ref_planes)

            def pass1(k: int, i: int):
                run = run_list[i]
                img = first if i == 0 else run.read()
                if img.shape != first.shape:
                    raise InputError(f"{run.path}: image is {img.shape[1]}x{img.shape[0]}x{img.shape[2]} but "
                                     f"{run_list[0].path} is {width}x{height}x{n_channels}; all runs of an "
                                     "ensemble must have the same size and channels")
                part = partials[k]
                pixels, lum = part.buffers(img.shape)
                np.copyto(pixels, img)  # float64 once, for the mean and the luminance
                luminance(pixels, out=lum)
                # any NaN or Inf pixel in any channel makes the luminance sum non-finite (all
                # weights are positive; float32 values cannot overflow float64)
                total_lum = float(lum.sum())
                if not math.isfinite(total_lum):
                    part.nonfinite[i] = int(np.count_nonzero(~np.isfinite(img).all(axis=2)))
                    advance()
                    return
                part.sums[i] = total_lum
                part.mean.add(pixels)
                region_planes = [lum[rows, cols]] + [pixels[rows, cols, "RGB".index(ch)] for ch in planes[1:]]
                if contexts is not None:
                    for ch, p in zip(planes, region_planes):
                        part.errors[ch].add(i, p, run.spp)
                else:
                    cache.write(i, region_planes)
                advance()

            _run_striped(n, workers, pass1)
            total = partials[0]
            for part in partials[1:]:
                total.mean.merge(part.mean)
                total.nonfinite.update(part.nonfinite)
                total.sums.update(part.sums)
            merge_errors()
            refuse_identical_runs(run_list, total.sums)

            dropped = sorted(total.nonfinite)
            if dropped and not drop_nonfinite_runs:
                lines = [f"{run_list[i].path}: {total.nonfinite[i]} pixels are NaN or Inf" for i in dropped]
                raise InputError("; ".join(lines[:10]) + (f"; and {len(lines) - 10} more runs" if len(lines) > 10 else "")
                                 + ". Fix the renderer's output, or pass --drop-nonfinite-runs "
                                 "(drop_nonfinite_runs=True) to exclude these runs (they are listed in the JSON)")
            kept = [i for i in range(n) if i not in total.nonfinite]
            if len(kept) < 2:
                raise InputError(f"{run_list[0].path.parent}: only {len(kept)} run(s) left after dropping "
                                 f"{len(dropped)} with non-finite pixels; N >= 2 runs are needed")
            mean_image = total.mean.mean()

            if contexts is None:
                crop = mean_image[rows, cols]
                contexts = start_errors({ch: plane(crop, ch) for ch in planes})
                if bar is not None:
                    bar.update(task, description="errors", completed=0, total=len(kept))

                def pass2(k: int, j: int):
                    i = kept[j]
                    slot = cache.read(i)
                    for c, ch in enumerate(planes):
                        partials[k].errors[ch].add(i, slot[c], run_list[i].spp)
                    del slot
                    advance()

                _run_striped(len(kept), workers, pass2)
                merge_errors()
    finally:
        if cache is not None:
            cache.close()

    kept_runs = [run_list[i] for i in kept]
    tau = float(np.mean([r.seconds / r.spp for r in kept_runs]))
    mean_spp = float(np.mean([r.spp for r in kept_runs]))
    common = dict(
        time_per_sample=tau, mean_spp=mean_spp, frequency=operator.frequency.copy(), mean_image=mean_image,
        reference=_reference_name(reference), error="relative" if relative else "absolute",
        region=reg.as_dict(), runs=[r.as_dict() for r in kept_runs],
        dropped_runs=[{"path": str(run_list[i].path), "nonfinite_pixels": total.nonfinite[i]} for i in dropped],
        scene=scene, algorithm=algorithm, source=source, drop_nonfinite_runs=bool(drop_nonfinite_runs),
    )
    descs = {}
    for ch in planes[1:] + planes[:1]:  # the channels first: the Y descriptor holds them
        res = total.errors[ch].finalize(tau)
        descs[ch] = Descriptor(
            name=name, n=res["n"], mse=res["mse"], mse_variance=res["mse_variance"], rmse=res["rmse"],
            rmse_std=res["rmse_std"], ese_mean=res["ese_mean"], ese_bands=res["ese_bands"], sdpp=res["sdpp"],
            covariance=res["covariance"], mse_per_run=res["mse_per_run"], channel=ch, **common,
            **_statistics(res, with_reference=reference is not None, spp=[r.spp for r in kept_runs],
                          noise=None if ref_noise is None else _noise_share(ref_noise[ch], ref_planes[ch], relative,
                                                                            tau, mean_spp)),
            **(_run_errors(kept_runs, res["mse_per_run"], contexts[ch], (rows, cols), ch, tau) if ch == "Y" else {}),
            **({"channels": {c: descs[c] for c in planes[1:]}} if ch == "Y" else {}),
        )
    desc = descs["Y"]
    if out is not None:
        desc.save(out)
    return desc


def _as_runs(runs, *, reference, spp, seconds) -> list[Run]:
    if isinstance(runs, (list, tuple)) and runs and all(isinstance(r, Run) for r in runs):
        return list(runs)
    if isinstance(runs, np.ndarray) or (isinstance(runs, (list, tuple)) and runs
                                        and all(isinstance(r, np.ndarray) for r in runs)):
        return _array_runs(runs, spp=spp, seconds=seconds)
    exclude = [reference] if isinstance(reference, (str, os.PathLike)) else []
    paths = collect_run_paths(runs, exclude=exclude)
    return resolve_runs(paths, spp=spp, seconds=seconds)


def _run_errors(runs: Sequence[Run], m: np.ndarray, context: ErrorContext, crop, ch: str, tau: float) -> dict:
    """The best, median and worst run's time-normalised error image (float32, the region), so that
    the report shows them without the runs; the three are decoded once more (the median is known
    only at the end)."""
    rows, cols = crop
    order = np.argsort(m, kind="stable")
    picks = [int(order[0]), int(order[(m.size - 1) // 2]), int(order[-1])]
    images = []
    for i in picks:
        pixels = np.asarray(runs[i].read(), dtype=np.float64)[rows, cols]
        images.append(context.error(plane(pixels, ch), runs[i].spp) * math.sqrt(tau))
    return {"run_errors": np.stack(images).astype(np.float32), "run_errors_index": np.array(picks)}


def _statistics(res: dict, *, with_reference: bool, spp: Sequence[float],
                noise: tuple[float, float] | None = None) -> dict:
    """The descriptor's intervals, tail diagnosis and corrections from an accumulator's result.

    ``noise`` is a reference's own noise as (its share of mse per second, its share of bias2), for a
    reference rendered by lterror; they are subtracted in ``mse_corrected`` and ``bias2_corrected``.
    """
    from lterror.errors import warn
    from lterror.stats import column_mean_intervals, mean_interval_method, refless_factor, tail_index

    m = res["mse_per_run"]
    low, high = bootstrap_mse_interval(m)
    factor = 1.0 if with_reference else refless_factor(np.asarray(spp))
    share_mse, share_bias2 = noise if noise is not None else (0.0, 0.0)
    tail = tail_index(m)
    out = dict(
        expected_mse_combined=res["variance_combined"] + (res["bias2_raw"] if with_reference else 0.0),
        bias2=res["bias2_raw"] if with_reference else None, variance_combined=res["variance_combined"],
        mse_ci95=(low, high), interval_method=mean_interval_method(len(m)), refless_factor=factor,
        mse_corrected=(res["mse"] - share_mse) / factor,
        mse_corrected_ci95=((low - share_mse) / factor, (high - share_mse) / factor),
        ese_mean_ci95=column_mean_intervals(res["spectra"]),
        **{k: res[k] for k in ("mse_vs_n_k", "mse_vs_n_proxy") if k in res},
        mse_vs_n_naive=res.get("mse_vs_n_naive") if with_reference else None,
        reference_noise_known=noise is not None if with_reference else None,
    )
    if noise is not None:
        out.update(reference_noise_mse=share_mse, reference_noise_bias2=share_bias2,
                   bias2_corrected=res["bias2_raw"] - share_bias2)
        if share_mse > 0.1 * res["mse"]:
            warn(f"the reference's own noise is {share_mse / res['mse']:.0%} of the mse (over 10 %): render the "
                 "reference with more runs or samples; mse_corrected has it subtracted")
    if tail is not None:
        out.update(tail_index=tail.alpha, tail_index_se=tail.alpha_se, tail_k=tail.k, heavy_tail=tail.heavy)
    if with_reference and res["bias2_ci95"] is not None:
        lo, hi = (x - share_bias2 for x in res["bias2_ci95"])
        out.update(bias2_ci95=(lo, hi), bias_significant=bool(lo > 0.0))
    return out


REFERENCE_RECORD_FORMAT = "lterror-reference"


def reference_noise(reference, shape: tuple[int, int], planes: Sequence[str], crop) -> dict | None:
    """Per-pixel variance of a reference rendered by lterror (the mean of M runs), per analysis
    plane, cropped to the region; None for any other reference (its noise is unknown).

    Such a reference ``NAME.exr`` has ``NAME.json`` beside it (format ``lterror-reference``) naming
    ``NAME.variance.npy`` (the variance of the mean per pixel and channel, ``H x W x C``) and
    ``NAME.variance-Y.npy`` (that of its luminance, ``H x W``: the channels' noise is correlated, so
    the luminance's cannot be derived from theirs), or says ``"exact": true`` (a known truth, such
    as the example model's mean: no noise).
    """
    import json

    if not isinstance(reference, (str, os.PathLike)):
        return None
    path = Path(reference)
    record = path.with_suffix(".json")
    if not record.is_file():
        return None
    try:
        meta = json.loads(record.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(meta, dict) or meta.get("format") != REFERENCE_RECORD_FORMAT:
        return None
    rows, cols = crop
    if meta.get("exact") is True:  # a known truth (the example model's mean): no noise at all
        return {ch: np.zeros((rows.stop - rows.start, cols.stop - cols.start)) for ch in planes}
    out = {}
    try:
        for ch in planes:
            if ch == "Y":
                var = np.load(path.with_name(meta["variance_luminance"]), allow_pickle=False)
            else:
                var = np.load(path.with_name(meta["variance"]), allow_pickle=False)[..., "RGB".index(ch)]
            if var.shape[:2] != shape:
                raise ValueError(f"variance of {var.shape[1]}x{var.shape[0]} pixels")
            out[ch] = np.asarray(var, dtype=np.float64)[rows, cols]
    except (OSError, ValueError, KeyError, IndexError) as exc:
        raise InputError(f"{record}: the noise record of this reference cannot be used ({exc}); render the "
                         "reference again with `lterror generate`") from None
    return out


def _noise_share(variance: np.ndarray, y_ref: np.ndarray, relative: bool, tau: float,
                 mean_spp: float) -> tuple[float, float]:
    """A noisy reference's expected share of mse per second and of bias2.

    With ``Y_ref = mu + eta``, ``eta`` independent of the runs with per-pixel variance ``v``,
    ``E[m_n] = tau spp_n mean(sigma_n^2 + b^2 + v)`` and ``E[bias2] = b^2 + mean(v)`` (divided by
    ``(Y_ref + 0.001)^2`` for relative error).
    """
    v = variance / (y_ref + RELATIVE_EPSILON) ** 2 if relative else variance
    bias_share = float(np.mean(v))
    return tau * mean_spp * bias_share, bias_share


def _check_folder(folder, option: str, *, create: bool) -> None:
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


def analyze_study(study_dir: str | os.PathLike, *, out: str | os.PathLike | None = None,
                  progress: bool = False, **options) -> list[Descriptor]:
    """Analyse every (scene, algorithm) of a study directory made by ``lterror generate``.

    Descriptors are written to ``out`` (default ``STUDY_DIR/descriptors``) as
    ``<scene slug>/<algorithm slug>.{npz,json}`` (:func:`lterror.naming.pair_path`, the rule of the
    runs' folders); ``options`` are those of :func:`analyze`. A scene with a reference image in
    the study is analysed against it unless ``reference=`` is given. A pair with fewer than two
    finished runs is left out with a warning naming it, and a pair with fewer finished runs than
    the study asks for (a study still being generated) is analysed with a warning saying so.
    """
    from lterror.errors import warn
    from lterror.manifest import Manifest, find_study_manifest

    root = Path(study_dir)
    mpath = root / "manifest.sqlite"
    if not mpath.is_file():
        found = find_study_manifest(root)
        raise InputError(f"{root}: not a study directory (no manifest.sqlite)"
                         + (f"; the study is {Path(found).parent}" if found else
                            "; make one with `lterror generate STUDY.toml --out DIR`"))
    out = root / "descriptors" if out is None else Path(out)
    _check_folder(out, "out", create=True)
    with Manifest(mpath) as manifest:
        pairs = manifest.pairs()
        wanted = int(manifest.study_value("runs") or 0)
        rows_of = {pair: sorted(manifest.runs(scene=pair[0], algorithm=pair[1], status="done"),
                                key=lambda r: r["idx"]) for pair in pairs}
        references = {scene: _study_reference(manifest, root, scene) for scene, _ in pairs}
    results, left_out = [], []
    for scene, algorithm in pairs:
        rows = rows_of[(scene, algorithm)]
        if len(rows) < 2:
            left_out.append(f"{scene}/{algorithm} ({len(rows)} finished run{'s' if len(rows) != 1 else ''})")
            continue
        if len(rows) < wanted:
            warn(f"{scene}/{algorithm}: {len(rows)} of {wanted} runs are finished; its descriptor describes "
                 "those (run `lterror generate` again to finish the study, then analyse again)")
        runs = [Run(root / r["path"], float(r["spp"]), float(r["seconds"]),
                    None if r.get("seed") is None else int(r["seed"])) for r in rows]
        opts = dict(options)
        if opts.get("reference") is None and references[scene] is not None:
            opts["reference"] = references[scene]
        desc = analyze(runs, name=algorithm, scene=scene, algorithm=algorithm, source=str(root),
                       progress=progress, **opts)
        desc.save(out)
        _remove_superseded(out, desc)
        results.append(desc)
    if not results:
        raise InputError(f"{mpath}: no (scene, algorithm) of the study has two finished runs yet; run "
                         "`lterror generate` first")
    if left_out:
        warn(f"left out, with fewer than the 2 finished runs the method needs: {', '.join(left_out)}; run "
             "`lterror generate` again to render them")
    return results


def _remove_superseded(out: Path, desc: Descriptor) -> None:
    """Remove this pair's descriptor files in the flat ``<scene>--<algorithm>`` naming of lterror
    before 0.2, which two pairs could share; only files whose JSON names this very pair go."""
    from lterror.descriptor import load
    from lterror.naming import slugify

    old = out / slugify(f"{desc.scene}--{desc.name}")
    for ch in ("", *(f"-{c}" for c in desc.channels)):
        jpath, npath = old.with_name(old.name + ch + ".json"), old.with_name(old.name + ch + ".npz")
        if not jpath.is_file():
            continue
        try:
            prior = load(jpath)
        except InputError:
            continue
        if (prior.scene, prior.algorithm, prior.name) == (desc.scene, desc.algorithm, desc.name):
            jpath.unlink()
            npath.unlink(missing_ok=True)


def _study_reference(manifest, root: Path, scene: str) -> Path | None:
    """The reference image the study file gives for ``scene``, if any."""
    for info in manifest.pair_info():
        if info.get("scene") == scene and info.get("reference"):
            ref = Path(info["reference"])
            return ref if ref.is_absolute() else root / ref
    return None


def _reference_pixels(reference) -> np.ndarray:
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


def _reference_name(reference) -> str:
    if reference is None:
        return "mean"
    return "<array>" if isinstance(reference, np.ndarray) else str(reference)
