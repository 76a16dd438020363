"""The descriptor's statistics beside METHOD.md's names: intervals, the tail diagnosis, the
corrections for a reference-less mse and for a reference's own noise, and the single runs' errors."""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Sequence

import numpy as np

from lterror.ensemble import RELATIVE_EPSILON, EnsembleResult, ErrorContext, plane
from lterror.errors import InputError
from lterror.io.runsets import Run


def bootstrap_mse_interval(m: np.ndarray, *, confidence: float = 0.95, resamples: int = 4000,
                           seed: int = 0) -> tuple[float, float]:
    """Interval for the mean of the ``m_n``: :func:`lterror.stats.mean_interval` (bootstrap-t).

    Resampling is over runs with a fixed seed, so the interval is reproducible. Its coverage is
    measured in ``benchmarks/coverage.py`` (docs/statistics.md).
    """
    from lterror.stats import mean_interval

    return mean_interval(m, confidence=confidence, resamples=resamples, seed=seed)


def extreme_runs(m: Sequence[float]) -> list[int]:
    """Positions of the best, median and worst run by m_n (stable ranks)."""
    order = np.argsort(np.asarray(m), kind="stable")
    return [int(order[0]), int(order[(len(order) - 1) // 2]), int(order[-1])]


def run_errors(runs: Sequence[Run], m: np.ndarray, context: ErrorContext, crop, ch: str, tau: float,
               cached: dict[int, np.ndarray] | None = None) -> dict:
    """The best, median and worst run's time-normalised error image (float32, the region), so that
    the report shows them without the runs. ``cached`` gives their region planes where the
    analysis still had them (reference-less: its cache); otherwise the three are decoded once
    more (the median is known only at the end)."""
    rows, cols = crop
    picks = extreme_runs(m)
    images = []
    for i in picks:
        region = (cached or {}).get(i)
        if region is None:
            region = plane(np.asarray(runs[i].read(), dtype=np.float64)[rows, cols], ch)
        images.append(context.error(region, runs[i].spp) * math.sqrt(tau))
    return {"run_errors": np.stack(images).astype(np.float32), "run_errors_index": np.array(picks)}


def mean_error_spectra(plan, context: ErrorContext, acc, kept: Sequence[int], mean_image: np.ndarray, ch: str,
                       tau: float, mean_spp: float) -> dict:
    """The radial power spectrum of the mean of the runs' errors, time-normalised like the runs':
    ``E = (Ybar - Y_ref) sqrt(tau mean_spp)`` (relative: over ``Y_ref + 0.001``), METHOD.md 3.9-10.

    Its expectation is the squared bias's spectrum plus the runs' variance spectrum over N, so
    with the runs' mean spectrum it splits the error power into its two parts
    (:func:`lterror.convergence`); zero without a reference (the mean is the reference). With a
    reference also, for the delete-a-group jackknife of that split, the same spectrum and the
    MSE of the mean without each group of runs (runs ``index mod 10``, as bias2's jackknife):
    ``ese_of_mean_jackknife`` (groups x bins), ``mse_of_mean_jackknife`` (groups, image units)
    and ``run_group`` (each run's group, in the descriptor's run order).
    """
    scale = math.sqrt(tau)
    reference = context.reference
    # one set of buffers for the up to 11 spectra (fresh 2 MB temporaries cost page faults here)
    error, squares = np.empty_like(reference), np.empty_like(reference)
    half = np.empty((reference.shape[0], reference.shape[1] // 2 + 1), dtype=np.complex128)

    def spectrum(mean_d):
        np.add(reference, mean_d, out=error)
        e = context.error(error, mean_spp, out=error, difference=error)
        e *= scale
        a = plan.operator.radial_average(e, out=half)
        return a, float(np.mean(np.multiply(e, e, out=squares))) / (tau * mean_spp)

    out = {"ese_of_mean": spectrum(plane(plan.region.crop(mean_image), ch) - reference)[0]}
    if not getattr(acc, "groups", 0) or acc.group_count is None:
        return out
    n = int(acc.group_count.sum())
    total = acc.total_d()  # all runs' (the curves' running sum where the threads made them)
    used = [g for g in range(acc.groups) if acc.group_count[g] > 0 and n - acc.group_count[g] >= 2]
    if len(used) < 2:
        return out
    outside = np.empty_like(reference)

    def without(g):  # the mean difference of the runs outside group g
        np.subtract(total, acc.group_sum_d[g], out=outside)
        np.divide(outside, n - int(acc.group_count[g]), out=outside)
        return np.add(outside, acc.shift_d, out=outside)

    jack = [spectrum(without(g)) for g in range(acc.groups)]
    out.update(ese_of_mean_jackknife=np.stack([j[0] for j in jack]),
               mse_of_mean_jackknife=np.array([j[1] for j in jack]),
               run_group=np.array([i % acc.groups for i in kept], dtype=np.int64))
    return out


def statistics(res: EnsembleResult, *, with_reference: bool, spp: Sequence[float],
                noise: tuple[float, float] | None = None, warn=None) -> dict:
    """The descriptor's intervals, tail diagnosis and corrections from an accumulator's result.

    ``noise`` is a reference's own noise as (its share of mse per second, its share of bias2), for a
    reference rendered by lterror; they are subtracted in ``mse_corrected`` and ``bias2_corrected``.
    ``warn`` takes the warnings' messages (default :func:`lterror.errors.warn`; the analysis runs
    this on a thread and passes a list's ``append``, to warn from the caller's thread).
    """
    from lterror.stats import column_mean_intervals, mean_interval_method, refless_factor, tail_index

    if warn is None:
        from lterror.errors import warn
    m = res.mse_per_run
    # the ESE mean's intervals on another thread meanwhile (numpy work that releases the GIL)
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="lterror-ese-intervals") as pool:
        ese_ci = pool.submit(column_mean_intervals, res.spectra)
        low, high = bootstrap_mse_interval(m)
        ese_mean_ci95 = ese_ci.result()
    factor = 1.0 if with_reference else refless_factor(np.asarray(spp))
    share_mse, share_bias2 = noise if noise is not None else (0.0, 0.0)
    tail = tail_index(m)
    out = dict(
        expected_mse_combined=res.variance_combined + (res.bias2 if with_reference else 0.0),
        bias2=res.bias2 if with_reference else None, variance_combined=res.variance_combined,
        mse_ci95=(low, high), interval_method=mean_interval_method(len(m)), refless_factor=factor,
        mse_corrected=(res.mse - share_mse) / factor,
        mse_corrected_ci95=((low - share_mse) / factor, (high - share_mse) / factor),
        ese_mean_ci95=ese_mean_ci95, ese_runs=res.spectra,
        mse_vs_n_k=res.mse_vs_n_k, mse_vs_n_proxy=res.mse_vs_n_proxy,
        mse_vs_n_naive=res.mse_vs_n_naive if with_reference else None,
        reference_noise_known=noise is not None if with_reference else None,
    )
    if noise is not None:
        out.update(reference_noise_mse=share_mse, reference_noise_bias2=share_bias2,
                   bias2_corrected=res.bias2 - share_bias2)
        if share_mse > 0.1 * res.mse:
            warn(f"the reference's own noise is {share_mse / res.mse:.0%} of the mse (over 10 %): render the "
                 "reference with more runs or samples; mse_corrected has it subtracted")
    if tail is not None:
        out.update(tail_index=tail.alpha, tail_index_se=tail.alpha_se, tail_k=tail.k, heavy_tail=tail.heavy)
    if with_reference and res.bias2_ci95 is not None:
        lo, hi = (x - share_bias2 for x in res.bias2_ci95)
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


def noise_share(variance: np.ndarray, y_ref: np.ndarray, relative: bool, tau: float,
                 mean_spp: float) -> tuple[float, float]:
    """A noisy reference's expected share of mse per second and of bias2.

    With ``Y_ref = mu + eta``, ``eta`` independent of the runs with per-pixel variance ``v``,
    ``E[m_n] = tau spp_n mean(sigma_n^2 + b^2 + v)`` and ``E[bias2] = b^2 + mean(v)`` (divided by
    ``(Y_ref + 0.001)^2`` for relative error).
    """
    v = variance / (y_ref + RELATIVE_EPSILON) ** 2 if relative else variance
    bias_share = float(np.mean(v))
    return tau * mean_spp * bias_share, bias_share


