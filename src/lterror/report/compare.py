"""Equal-time comparison of algorithms on one scene, honest about uncertainty.

Every descriptor's ``mse`` is normalised to one second of rendering (METHOD.md section 3.4), so
algorithms with different budgets are compared at equal time by their ``mse``. The uncertainty
comes from the N per-run values ``mse_per_run`` (m_n): each algorithm's interval is the
descriptor's own ``mse_ci95``; the ratios of the K algorithms' mse get *simultaneous* intervals
(:func:`lterror.stats.simultaneous_ratio_intervals`: a studentized bootstrap of the log ratio with
the max-t critical value over all K (K - 1) / 2 pairs, the runs of each algorithm resampled
independently), so that all of a scene's intervals, and every verdict read from them, hold together
at ``confidence``. A difference is reported only where an interval excludes 1; an algorithm is
"lowest error" only when it is significantly below every other one, otherwise the table says with
which it is tied. The family-wise error rate and the power are measured in
``benchmarks/coverage.py`` (docs/statistics.md).

The per-second figures hold only where the error variance falls as 1/time (METHOD.md section 4);
:data:`PER_SECOND_CAVEAT` says so, and every report states it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from lterror.errors import InputError

PER_SECOND_CAVEAT = (
    "All mse values are normalised to one second of rendering (mse per second: an algorithm run "
    "for T seconds has expected MSE of about mse / T). This holds when the error variance falls as "
    "1/time, as for independent Monte Carlo samples. It does not hold for bias (which does not "
    "shrink with time), for quasi-Monte Carlo samplers, or for the start-up phase of Markov chains; "
    "for those the per-second figures and the equal-time ranking describe the runs' own budget only."
)


@dataclass(frozen=True)
class Row:
    """One algorithm's line of a comparison table.

    Attributes
    ----------
    name, label : str
        The descriptor's ``name`` and ``label`` (METHOD.md section 3.12).
    n : int
        Number of runs.
    mse : float
        Time-normalised mse (per second), as in the descriptor (``ratio`` is of ``mse_corrected``).
    mse_ci95 : tuple of float
        95 % interval of ``mse``.
    expected_mse_combined : float
        Proxy estimate of the expected MSE of the mean of the N runs (image units).
    ratio : float
        ``mse / best mse`` (1 for the best).
    ratio_ci95 : tuple of float
        Bootstrap interval of ``ratio`` (``(1, 1)`` for the best), at ``ratio_confidence``.
    ratio_confidence : float
        Coverage of the scene's ratio intervals taken together (simultaneous over all pairs).
    significant : bool
        The best algorithm's error is lower than this one's at the stated confidence.
    verdict : str
        Human-readable conclusion, e.g. ``"pt has lower error than mlt: ratio 0.61, 95 % interval
        0.52-0.72"``, ``"no significant difference ..."`` or, for the best, ``"lowest error ..."`` or
        ``"... tied for the lowest error"``.
    """

    name: str
    label: str
    n: int
    mse: float
    mse_ci95: tuple[float, float]
    expected_mse_combined: float
    ratio: float
    ratio_ci95: tuple[float, float]
    ratio_confidence: float
    significant: bool
    verdict: str
    is_best: bool


def _fmt(x: float) -> str:
    if not np.isfinite(x):
        return str(x)
    if 0.1 <= abs(x) < 100:
        return f"{x:.2f}"
    if abs(x) >= 100:
        return f"{x:.3g}"
    # two significant digits, trailing zeros kept: 0.013, 0.010 (not 0.01)
    return np.format_float_positional(x, precision=2, unique=False, fractional=False, trim="k") \
        if abs(x) >= 1e-4 else f"{x:.1e}"


def ratio_interval(m_a: np.ndarray, m_b: np.ndarray, *, confidence: float = 0.95,
                   resamples: int = 4000, seed: int = 0) -> tuple[float, float, float]:
    """Ratio ``mean(m_a) / mean(m_b)`` with its bootstrap-t interval over runs.

    The interval of one pair, :func:`lterror.stats.simultaneous_ratio_intervals` with K = 2: the
    studentized bootstrap of the log ratio (runs of each ensemble resampled independently),
    symmetric on the log scale. Its coverage for skewed and heavy-tailed m_n is measured in
    ``benchmarks/coverage.py``.

    Parameters
    ----------
    m_a, m_b : array_like
        Per-run MSE of two independent ensembles (at least 2 each).
    confidence : float, optional
        Coverage of the interval.
    resamples : int, optional
        Bootstrap resamples.
    seed : int, optional
        Seed of the resampling, so that a report is reproducible.

    Returns
    -------
    (ratio, low, high) : tuple of float
    """
    from lterror.stats import simultaneous_ratio_intervals

    a = np.asarray(m_a, dtype=np.float64)
    b = np.asarray(m_b, dtype=np.float64)
    if a.size < 2 or b.size < 2:
        raise InputError(f"a ratio interval needs at least 2 runs per algorithm (got {a.size} and {b.size})")
    ratio, low, high, _ = simultaneous_ratio_intervals([a, b], confidence=confidence, resamples=resamples,
                                                       seed=seed)
    return float(ratio[0, 1]), float(low[0, 1]), float(high[0, 1])


def verdict(name_a: str, name_b: str, ratio: float, low: float, high: float, *,
            confidence: float = 0.95) -> tuple[bool, str]:
    """Say whether ``a`` has lower error than ``b`` given their mse ratio ``a / b`` and interval.

    Returns
    -------
    (significant, text) : tuple
        ``significant`` is True when the whole interval lies below 1.
    """
    pct = f"{confidence * 100:.3g} %"
    span = f"ratio {_fmt(ratio)}, {pct} interval {_fmt(low)}-{_fmt(high)}"
    if high < 1.0:
        return True, f"{name_a} has lower error than {name_b}: {span}"
    return False, f"no significant difference between {name_a} and {name_b} ({span})"


def _mse_ci(desc) -> tuple[float, float]:
    lo, hi = desc.mse_ci95  # the analysis's BCa interval (a required descriptor field)
    return float(lo), float(hi)


def compare(descriptors: Sequence, *, confidence: float = 0.95, resamples: int = 4000,
            seed: int = 0) -> list[Row]:
    """Rank algorithms of one scene at equal time, with intervals that hold together.

    Parameters
    ----------
    descriptors : sequence of Descriptor
        One per algorithm, same scene (and region).
    confidence : float, optional
        Family-wise coverage: all K (K - 1) / 2 ratio intervals hold together at this level
        (:func:`lterror.stats.simultaneous_ratio_intervals`), so every verdict of the scene does.
    resamples, seed : int, optional
        Bootstrap settings.

    Returns
    -------
    list of Row
        In the order given; the lowest mse has ``is_best`` set and ratio 1. Its verdict is "lowest
        error" only when its error is significantly lower than every other's; otherwise it names
        the algorithms it is tied with.
    """
    from lterror.stats import simultaneous_ratio_intervals

    from lterror.descriptor import check_comparable, check_independent

    descriptors = list(descriptors)
    if not descriptors:
        raise InputError("nothing to compare: no descriptors")
    check_comparable(descriptors)
    check_independent(descriptors)
    # reference-less ensembles of different N or budgets are compared by their corrected mse
    mses = [float(d.mse_corrected if d.mse_corrected is not None else d.mse) for d in descriptors]
    best_i = int(np.nanargmin(mses))
    best = descriptors[best_i]
    k = len(descriptors)
    if k > 1:
        runs = [np.asarray(d.mse_per_run, dtype=np.float64) / float(d.refless_factor or 1.0) for d in descriptors]
        if any(r.size < 2 for r in runs):
            raise InputError("a comparison needs at least 2 runs per algorithm (got "
                             + ", ".join(f"{d.name}: {r.size}" for d, r in zip(descriptors, runs)) + ")")
        # resampled in a canonical order (by name), so that the same algorithms give the same
        # intervals whatever order they are listed in (the bootstrap draws depend on the order)
        order = sorted(range(k), key=lambda i: (str(descriptors[i].name), i))
        _, low_s, high_s, _ = simultaneous_ratio_intervals([runs[i] for i in order], confidence=confidence,
                                                           resamples=resamples, seed=seed)
        back = np.argsort(order)
        low, high = low_s[np.ix_(back, back)], high_s[np.ix_(back, back)]
    pct = f"{confidence * 100:.3g} %"
    rows: list[Row] = []
    tied = []
    for i, d in enumerate(descriptors):
        common = dict(name=d.name, label=d.label, n=int(d.n), mse=float(d.mse), mse_ci95=_mse_ci(d),
                      expected_mse_combined=float(d.expected_mse_combined), ratio_confidence=confidence)
        if i == best_i:
            rows.append(None)  # filled in below, once the ties are known
            continue
        r, lo, hi = mses[best_i] / mses[i], float(low[best_i, i]), float(high[best_i, i])
        sig, text = verdict(best.name, d.name, r, lo, hi, confidence=confidence)
        if not sig:
            tied.append(d.name)
        # the verdict's ratio is best / this (< 1), the table's is this / best (>= 1)
        rows.append(Row(**common, ratio=mses[i] / mses[best_i], ratio_ci95=(float(low[i, best_i]),
                                                                             float(high[i, best_i])),
                        significant=sig, verdict=text, is_best=False))
    if k == 1:
        text = "only algorithm"
    elif not tied:
        text = f"lowest error: significantly below every other algorithm ({pct}, all pairs together)"
    else:
        text = (f"lowest mse, but not significantly below {', '.join(tied)} ({pct}, all pairs together): "
                "tied for the lowest error")
    rows[best_i] = Row(name=best.name, label=best.label, n=int(best.n), mse=float(best.mse), mse_ci95=_mse_ci(best),
                       expected_mse_combined=float(best.expected_mse_combined), ratio=1.0, ratio_ci95=(1.0, 1.0),
                       ratio_confidence=confidence, significant=False, verdict=text, is_best=True)
    return rows


#: two-sided per-pixel significance level of the mean-image comparison
DISAGREEMENT_P = 0.05
#: share of disagreeing pixels above which the report warns: five times the share expected by
#: chance, so that correlated (blotchy) noise, which makes the share vary more, rarely triggers it
#: (example model, 32x32, N = 6 and 12, with and without blotches and fireflies: mean 0.04-0.05,
#: largest of 30 pairs 0.12; pt versus ptracer in the demo: 0.27-0.33)
DISAGREEMENT_SHARE = 0.25


def mean_disagreement(a, b) -> float | None:
    """Share of region pixels where the mean images of two ensembles differ significantly.

    A pixel differs when ``|Ybar_a - Ybar_b| > t * sqrt(se_a^2 + se_b^2)``, ``t`` the Student-t
    quantile for a two-sided p of :data:`DISAGREEMENT_P` with ``min(N) - 1`` degrees of freedom (the
    standard errors come from few runs), so about 5 % of the pixels differ by chance; a share above
    :data:`DISAGREEMENT_SHARE` is a systematic difference. (One pixel at a time has little power at
    small N; the share over all pixels has much more.)

    An equal-time comparison of mse assumes that the algorithms converge to the same image. The
    per-pixel variance of one run follows from the descriptor's SDpp (``V / (tau spp)``, METHOD.md
    3.4 and 3.7), that of the mean of N runs from dividing by N. With a reference, V also holds the
    squared bias, which only makes the test more lenient.

    Returns
    -------
    float or None
        None for relative-error descriptors or regions that differ (not comparable this way).
    """
    from lterror.ensemble import plane
    from lterror.report._runs import region_slice

    if a.error != "absolute" or b.error != "absolute" or np.shape(a.sdpp) != np.shape(b.sdpp):
        return None
    if np.shape(a.mean_image) != np.shape(b.mean_image) or a.region != b.region:
        return None

    def mean_and_se2(d):
        img = np.asarray(d.mean_image)
        rows, cols = region_slice(d, img.shape)
        y = plane(img[rows, cols], d.channel or "Y")
        var_run = np.asarray(d.sdpp, dtype=np.float64) ** 2 / (float(d.time_per_sample) * float(d.mean_spp))
        return y, var_run / int(d.n)

    # scipy.special's inverse of Student's t CDF (what scipy.stats.t.ppf calls) without the
    # second that importing scipy.stats costs
    from scipy.special import stdtrit

    ya, sa = mean_and_se2(a)
    yb, sb = mean_and_se2(b)
    threshold = float(stdtrit(max(1, min(int(a.n), int(b.n)) - 1), 1.0 - DISAGREEMENT_P / 2.0))
    return float(np.mean(np.abs(ya - yb) > threshold * np.sqrt(sa + sb)))


#: the image means of two ensembles disagree beyond this many standard errors (|z| > 4.5: a false
#: failure about 7e-6 for normal run means, about 6e-5 for Student t with 39 degrees of freedom)
IMAGE_MEAN_Z = 4.5


def image_mean_z(a, b) -> float | None:
    """The difference of two ensembles' mean image means over the region, in standard errors.

    One run's region mean has variance ``mean_n (DC_n / (P^2 tau spp_n)) - bias^2``: the DC term
    of each run's spectrum (``ese_runs[:, 0]``, METHOD.md 3.9-10) is ``tau spp_n (sum_p E_n)^2``
    over the region's ``P`` pixels, and with a reference the squared mean error of the ensemble
    is taken off (without one the runs' errors are about their own mean already). The standard
    error of an ensemble's mean is that over ``N``. None where not comparable (relative error,
    other regions, no per-run spectra).
    """
    from lterror.ensemble import plane
    from lterror.report._runs import region_slice

    if a.error != "absolute" or b.error != "absolute" or a.region != b.region:
        return None
    if getattr(a, "ese_runs", None) is None or getattr(b, "ese_runs", None) is None:
        return None

    def mean_and_se2(d):
        img = np.asarray(d.mean_image)
        rows, cols = region_slice(d, img.shape)
        y = plane(img[rows, cols], d.channel or "Y")
        pixels = y.size
        spp = np.array([float(r["spp"]) for r in d.runs]) if len(d.runs or []) == int(d.n) else float(d.mean_spp)
        dc = np.asarray(d.ese_runs, dtype=np.float64)[:, 0] / (pixels ** 2 * float(d.time_per_sample) * spp)
        second = float(dc.mean())
        if str(d.reference) != "mean" and d.bias2 is not None:
            second -= float(np.mean(np.asarray(d.bias_image))) ** 2 if getattr(d, "bias_image", None) is not None \
                else 0.0
        n = int(d.n)
        return float(y.mean()), max(second, 0.0) * n / max(n - 1, 1) / n

    ma, sa = mean_and_se2(a)
    mb, sb = mean_and_se2(b)
    return float((ma - mb) / np.sqrt(sa + sb)) if sa + sb > 0 else None


def agreement_notes(descriptors: Sequence) -> list[str]:
    """Warnings for pairs of algorithms whose mean images disagree (see :func:`mean_disagreement`)."""
    notes = []
    ds = list(descriptors)
    for i in range(len(ds)):
        for j in range(i + 1, len(ds)):
            share = mean_disagreement(ds[i], ds[j])
            z = image_mean_z(ds[i], ds[j]) if share is not None and share <= DISAGREEMENT_SHARE else None
            if z is not None and abs(z) > IMAGE_MEAN_Z:
                notes.append(
                    f"The image means of {ds[i].name} and {ds[j].name} differ by {abs(z):.1f} standard errors "
                    f"(more than {IMAGE_MEAN_Z:g}), although few pixels differ one by one: a small bias over the "
                    "whole image (one is biased, or they render different light paths), so their mse values are "
                    "not a like-for-like comparison.")
            if share is not None and share > DISAGREEMENT_SHARE:
                notes.append(
                    f"The mean images of {ds[i].name} and {ds[j].name} differ significantly (per-pixel "
                    f"p < {DISAGREEMENT_P:g}; {DISAGREEMENT_P * 100:g} % expected by chance) in "
                    f"{share * 100:.0f} % of the pixels: they do not "
                    "converge to the same image (one is biased, or they render different light paths), "
                    "so their mse values are not a like-for-like comparison.")
    return notes
