"""``analyze``: many short runs in, one descriptor out (METHOD.md sections 3 and 4).

Each run is decoded exactly once. With a reference the analysis is a single pass. Without one, the
reference is the mean of the runs, which is only known after all runs have been seen: pass 1
decodes every run, adds it to the mean and stores its float64 analysis-region planes (lossless) in
a temporary cache (memory, or a file: :mod:`lterror.analysis.cache`); pass 2
computes the errors from the cache. The passes are the kernel's chunk
functions (:mod:`lterror.analysis.kernel`), scheduled by a :class:`~lterror.analysis.kernel.ThreadDriver`
and merged. Memory is independent of the number of runs except for the per-run MSEs and radial
spectra.
"""

from __future__ import annotations

import contextlib
import os
from concurrent.futures import ThreadPoolExecutor
from typing import Sequence

import numpy as np

from lterror.analysis.inputs import (as_runs, check_folder, reference_name, reference_pixels,
                                     refuse_identical_runs, refuse_repeated_runs)
from lterror.analysis.kernel import (Plan, ThreadDriver, open_cache, region_luminance,
                                     release_freed_heap, with_single_threaded_blas)
from lterror.analysis.statistics import (extreme_runs, mean_error_spectra, noise_share, reference_noise, run_errors,
                                         statistics)
from lterror.descriptor import Descriptor
from lterror.ensemble import plane
from lterror.errors import InputError, warn
from lterror.io.runsets import Run
from lterror.region import REGION_MODES, Region
from lterror.spectrum import annular_operator, radial_operator

#: kept for callers of lterror 0.1
REGIONS = REGION_MODES
CHANNELS = ("y", "rgb")  # compared lower-cased: "Y"/"RGB" as the output's channel names


def _progress(enabled: bool):
    if not enabled:
        return contextlib.nullcontext(None)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeRemainingColumn(), transient=True)


def _advancer(bar, description: str, total: int):
    """A thread-safe progress callback for one pass (or a no-op without a bar)."""
    if bar is None:
        return lambda: None
    import threading

    task = bar.add_task(description, total=total)
    lock = threading.Lock()

    def advance():
        with lock:
            bar.advance(task)

    return advance


class _Pending(dict):
    """Run position -> region plane, for :func:`run_errors`'s ``cached``: each value a future,
    waited for when it is asked for (an error in decoding is raised there)."""

    def get(self, key, default=None):
        future = super().get(key)
        return default if future is None else future.result()


#: the local ESE's tiles per side, the usual choice where ``tiles=`` asks for them (it is off by
#: default: one more FFT of the region per run, measured +11 % CPU of a whole analysis, docs/analysis.md)
DEFAULT_TILES = 4


def _merge_into(total, parts: list):
    """Merge ``parts`` into ``total`` in order, taking each out of the list: no merged state stays
    referenced (its memory is given back before the descriptor is made)."""
    while parts:
        total.merge(parts.pop(0))
    return total


def _tiles(reg: Region, tiles: int | None):
    """The local ESE's :class:`~lterror.spectrum.TileSpectra` of the region, or None."""
    from lterror.spectrum import MIN_TILE, TileSpectra

    if not tiles:
        return None
    try:
        return TileSpectra.of(reg.height, reg.width, tiles)
    except ValueError:
        raise InputError(f"tiles = {tiles}: {tiles} x {tiles} tiles of the {reg.width}x{reg.height} analysis region "
                         f"are smaller than {MIN_TILE}x{MIN_TILE} pixels; use fewer tiles (--tiles), or 0 for "
                         "none") from None


def _plan(runs: Sequence[Run], *, region: str, channels: str, relative: bool, with_reference: bool,
          tiles: int | None = None) -> Plan:
    """The fixed part of an analysis, from run 0 (decoded here, and not again)."""
    first = runs[0].read()
    height, width, n_channels = first.shape
    if min(height, width) < 2:
        raise InputError(f"{runs[0].path}: image of {height}x{width} pixels is smaller than 2x2")
    if channels == "rgb" and n_channels != 3:
        raise InputError(f"{runs[0].path}: channels='rgb' needs RGB runs, this one has 1 channel")
    reg = Region.of(height, width, region)
    operator = radial_operator(reg.height) if reg.mode == "center" else annular_operator(reg.height, reg.width)
    return Plan(runs=tuple(runs), shape=first.shape, region=reg,
                planes=("Y", *(("R", "G", "B") if channels == "rgb" else ())), relative=relative,
                operator=operator, with_reference=with_reference, first=first, tiles=_tiles(reg, tiles))


@with_single_threaded_blas
def analyze(
    runs: str | os.PathLike | Sequence[str | os.PathLike] | Sequence[Run],
    *,
    reference: str | os.PathLike | None = None,
    relative: bool = False,
    region: str = "center",
    channels: str = "Y",
    spp: float | None = None,
    seconds: float | None = None,
    name: str | None = None,
    out: str | os.PathLike | None = None,
    drop_nonfinite_runs: bool = False,
    workers: int | None = None,
    progress: bool = False,
    cache_dir: str | os.PathLike | None = None,
    tiles: int | None = None,
    client=None,
    keep_on_workers: bool = True,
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
    runs : path, sequence of paths, sequence of :class:`lterror.io.runsets.Run`, or arrays
        A folder of runs or the run files (taken in path order), or runs with their metadata, or
        the pixels themselves: an ``(N, H, W[, C])`` array or a list of ``(H, W[, C])`` arrays
        (float32 or float64, kept as given), which then need ``spp`` and ``seconds``.
    reference : path or array, optional
        Reference image of the same size; without one the mean of the runs is the reference. A
        reference rendered by lterror (a study's ``reference = {...}``) has its own noise subtracted
        in ``mse_corrected`` (:func:`lterror.analysis.reference_noise`).
    relative : bool
        Relative error ``E / (Y_ref + 0.001)`` instead of absolute error.
    region : {"center", "full"}
        ``"center"`` (the authors' centred power-of-two square, radial average by bilinear sampling)
        or ``"full"`` (the whole frame, any size, annular bins; see :func:`lterror.spectrum.annular_operator`).
    channels : {"Y", "RGB"} (any case)
        ``"RGB"`` adds one descriptor per colour channel (``descriptor.channels``, whose ``channel``
        is ``"R"``, ``"G"``, ``"B"``; the main descriptor's is ``"Y"``).
    spp, seconds : float or sequence of float, optional
        Sample budget and render seconds of every run (one number for all, or one per run for
        arrays), where no manifest or file name gives them.
    name : str, optional
        The algorithm's name in the label; default: the runs' folder name.
    out : path, optional
        Folder to save ``NAME.npz`` and ``NAME.json`` in (:meth:`Descriptor.save`); without it
        nothing is written. A study's descriptors are labelled with their scene and algorithm and
        saved by :func:`lterror.analysis.analyze_study` (or :meth:`Descriptor.labelled` then
        :meth:`Descriptor.save`).
    drop_nonfinite_runs : bool
        Exclude runs with NaN or Inf pixels (listed in ``dropped_runs``) instead of failing.
    workers : int, optional
        Threads for decoding and FFTs (default: the number of cores).
    progress : bool
        Show a progress bar.
    cache_dir : path, optional
        Put the reference-less mode's cache (8 bytes per region pixel, plane and run) in a
        temporary file in this folder. Without it the cache is kept in memory when it
        takes at most a quarter of the available memory, else in a file in the system's
        temporary folder (:func:`lterror.analysis.cache.open_cache`).
    tiles : int, optional
        The local ESE's tiles per side (``tile_ese``, :func:`lterror.maps.local_ese`), e.g. 4 for
        4 x 4 (:data:`DEFAULT_TILES`); default none (it costs one more FFT of the region per run).
    client : distributed.Client, optional
        Run the passes on this Dask cluster (:class:`lterror.analysis.dask.DaskPasses`: chunks of
        runs on the workers, their partial states merged in a tree); the runs must be readable on
        every worker. ``workers`` and ``cache_dir`` then do not apply.
    keep_on_workers : bool
        With ``client``, reference-less: keep each chunk's planes on its worker between the passes
        (each run decoded once) rather than decoding every run again in pass 2.

    Returns
    -------
    Descriptor

    Raises
    ------
    InputError
        Fewer than two runs, unreadable or mismatched images, non-finite pixels, missing metadata,
        a reference of the wrong size, or unknown options; the message names the file and the remedy.
    """
    if region not in REGION_MODES:
        raise InputError(f"region = {region!r} is not known; allowed values: {', '.join(REGION_MODES)}")
    channels = str(channels).lower()
    if channels not in CHANNELS:
        raise InputError(f"channels = {channels!r} is not known; allowed values: {', '.join(CHANNELS)}")
    driver = ThreadDriver(workers or os.cpu_count() or 1)
    check_folder(out, "out", create=True)
    check_folder(cache_dir, "cache_dir", create=False)

    # the reference is decoded on a thread while the runs are listed and run 0 is decoded (one
    # core idles there otherwise); its errors are raised below, after the runs' own
    reader = None if reference is None else ThreadPoolExecutor(max_workers=1, thread_name_prefix="lterror-reference")
    reference_read = None if reader is None else reader.submit(reference_pixels, reference)
    if reader is not None:
        reader.shutdown(wait=False)
    run_list = as_runs(runs, reference=reference, spp=spp, seconds=seconds)
    refuse_repeated_runs(run_list)
    if len(run_list) < 2:
        where = run_list[0].path if run_list else runs
        raise InputError(f"{where}: only {len(run_list)} run; the method needs N >= 2 independent runs "
                         "with different seeds (typically 50 or more)")
    if name is None:
        name = run_list[0].path.parent.name or "runs"
    if tiles is not None and (not isinstance(tiles, (int, np.integer)) or isinstance(tiles, bool) or tiles < 0):
        raise InputError(f"tiles = {tiles!r}: give a whole number of tiles per side (4 for 4 x 4), or 0 for none")
    plan = _plan(run_list, region=region, channels=channels, relative=relative, with_reference=reference is not None,
                 tiles=tiles)
    reg, planes = plan.region, plan.planes
    rows, cols = reg.rows, reg.cols
    height, width = plan.shape[:2]

    ref_planes = None
    if reference is not None:
        ref_img = reference_read.result()
        if ref_img.shape[:2] != (height, width):
            raise InputError(f"{reference}: reference is {ref_img.shape[1]}x{ref_img.shape[0]} pixels but the "
                             f"runs are {width}x{height}; use the reference rendered at the runs' resolution")
        if channels == "rgb" and ref_img.shape[2] != 3:
            raise InputError(f"{reference}: channels='rgb' needs an RGB reference")
        ref_planes = {ch: plane(ref_img[rows, cols], ch) for ch in planes}
    ref_noise = None if reference is None else reference_noise(reference, (height, width), planes, (rows, cols))

    n = len(run_list)
    cached_y = None  # the shown single runs' Y planes, where the passes still have them
    passes = None
    if client is not None:
        from lterror.analysis.dask import DaskPasses

        passes = DaskPasses(client, plan, keep=keep_on_workers)
    cache = None if ref_planes is not None or passes is not None else open_cache(
        n, (len(planes), reg.height, reg.width), directory=cache_dir)
    try:
        with _progress(progress) as bar:
            advance = _advancer(bar, "decoding" if cache is None else f"decoding (cache: {cache.where})", n)
            contexts = None if ref_planes is None else plan.contexts(ref_planes)
            if passes is not None:
                total = passes.decode(contexts, progress=advance)
            else:
                parts = driver.decode(plan, range(n), contexts=contexts, cache=cache, progress=advance,
                                      stream_curves=True)
                total = _merge_into(parts.pop(0), parts)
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

            if contexts is None:  # reference-less: pass 2 against the mean of the runs
                contexts = plan.contexts({ch: plane(reg.crop(mean_image), ch) for ch in planes})
                advance = _advancer(bar, "errors", len(kept))
                if passes is not None:
                    total.merge(passes.errors(contexts, kept, progress=advance))
                else:
                    _merge_into(total, driver.errors(plan, kept, contexts=contexts, cache=cache, progress=advance))
            # the single runs the descriptor shows: from a cache that still holds them (a file),
            # else decoded once more, on the threads (workers); pass 2 released the memory cache's
            # slots as it went
            run_mse = total.errors["Y"].run_mse
            shown = extreme_runs([run_mse[i] for i in kept])
            if passes is not None:
                got = passes.planes([kept[j] for j in shown])
                cached_y = {j: got[kept[j]] for j in shown}
            elif cache is not None and not any(cache.released(kept[j]) for j in shown):
                cached_y = {j: np.array(cache.read(kept[j])[0]) for j in shown}
            else:  # decoded on their own threads while finish() makes the rest (one core idles there)
                decoder = ThreadPoolExecutor(max_workers=driver.workers, thread_name_prefix="lterror-shown")
                cached_y = _Pending({j: decoder.submit(region_luminance, plan, kept[j]) for j in shown})
                decoder.shutdown(wait=False)
    finally:
        if cache is not None:
            cache.close()
        if passes is not None:
            passes.close()

    # the merged threads' states and the batches' buffers go back to the system, so that what is
    # made from here on (the descriptor's arrays, the NPZ's page cache) has memory that was in use
    # a moment ago rather than fresh pages (keep_freed_heap keeps freed memory in the process)
    total.release_buffers()
    release_freed_heap()
    desc = finish(plan, total, run_list, kept, name=name, reference=reference, ref_planes=ref_planes,
                  ref_noise=ref_noise, contexts=contexts, drop_nonfinite_runs=drop_nonfinite_runs,
                  cached_y=cached_y)
    if out is not None:
        desc.save(out)
    return desc


def finish(plan: Plan, total, run_list: Sequence[Run], kept: Sequence[int], *, name: str, reference,
           ref_planes, ref_noise, contexts, drop_nonfinite_runs: bool, cached_y=None,
           extremes: dict | None = None) -> Descriptor:
    """The descriptor (with its channel descriptors) from the merged state ``total`` of the runs
    ``kept`` of ``run_list`` (also what ``--add-to`` finishes with, :mod:`lterror.analysis.grow`);
    ``extremes`` replaces the best, median and worst runs' error images where given. ``total`` is
    consumed: the descriptor's state shares its sums."""
    from lterror.analysis.grow import reference_digest, state_arrays
    from lterror.maps import anisotropy

    relative, reg, planes = plan.relative, plan.region, plan.planes
    rows, cols = reg.rows, reg.cols
    dropped = sorted(total.nonfinite)
    mean_image = total.mean.mean()
    kept_runs = [run_list[i] for i in kept]
    tau = float(np.mean([r.seconds / r.spp for r in kept_runs]))
    mean_spp = float(np.mean([r.spp for r in kept_runs]))
    common = dict(
        time_per_sample=tau, mean_spp=mean_spp, frequency=plan.operator.frequency.copy(), mean_image=mean_image,
        reference=reference_name(reference), error="relative" if relative else "absolute",
        region=reg.as_dict(), runs=[r.as_dict() for r in kept_runs],
        dropped_runs=[{"path": str(run_list[i].path), "nonfinite_pixels": total.nonfinite[i]} for i in dropped],
        drop_nonfinite_runs=bool(drop_nonfinite_runs), reference_sha256=reference_digest(reference),
        inputs=len(run_list),
    )
    descs = {}
    # the intervals (bootstraps) on a second thread while this one makes the spectra and images:
    # both are numpy work that releases the GIL, and the other core idles otherwise
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="lterror-statistics")
    notes: list[str] = []  # the statistics' warnings, given on this thread (where the caller's filters are)
    for ch in planes[1:] + planes[:1]:  # the channels first: the Y descriptor holds them
        res = total.errors[ch].finalize(tau)
        stats = pool.submit(statistics, res, with_reference=reference is not None, spp=[r.spp for r in kept_runs],
                            noise=None if ref_noise is None else noise_share(ref_noise[ch], ref_planes[ch], relative,
                                                                              tau, mean_spp), warn=notes.append)
        spectra = mean_error_spectra(plan, contexts[ch], total.errors[ch], kept, mean_image, ch, tau, mean_spp)
        descs[ch] = Descriptor(
            name=name, n=res.n, mse=res.mse, mse_variance=res.mse_variance, rmse=res.rmse,
            rmse_std=res.rmse_std, ese_mean=res.ese_mean, ese_bands=res.ese_bands, sdpp=res.sdpp,
            covariance=res.covariance, mse_per_run=res.mse_per_run, channel=ch, **common,
            **spectra,
            **((extremes if extremes is not None else
                run_errors(kept_runs, res.mse_per_run, contexts[ch], (rows, cols), ch, tau, cached=cached_y))
               if ch == "Y" else {}),
            **({"channels": {c: descs[c] for c in planes[1:]}} if ch == "Y" else {}),
            error_moment4=res.moment4, spectrum_2d=res.spectrum_2d, anisotropy=anisotropy(res.spectrum_2d),
            **({"tile_ese": res.tile_ese, "tile_frequency": plan.tiles.frequency.copy(), "tiles": plan.tiles.tiles}
               if res.tile_ese is not None else {}),
            **({"bias_image": res.bias_image, "bias_se": res.bias_se} if reference is not None else {}),
            state=None if reference is None else state_arrays(total, ch, copy=False, result=res),
            **stats.result(),
        )
    pool.shutdown()
    for note in notes:
        warn(note)
    return descs["Y"]
