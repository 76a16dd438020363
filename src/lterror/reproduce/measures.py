"""What the paper's findings are about, measured on descriptors, each with a bootstrap interval.

Every measure here is a function of the runs' radial spectra ``a_n`` (``Descriptor.ese_runs``,
time normalised, input order) and per-run MSEs ``m_n``; its interval resamples the runs with
replacement (Efron's bootstrap, percentile interval on the log scale, where the measures are
ratios). Two descriptors are independent ensembles: each is resampled on its own.
``benchmarks/reproduce_measures.py`` measures the intervals' coverage (docs/reproduce.md).

Ratios of two means (the low/high ratio, and its ratio between two ensembles) get a studentized
bootstrap interval on the log scale, which covers better in heavy tails.

- :func:`low_high_ratio`: the ESE mean's power at low frequencies (r in [1, 8]) over its power in
  the upper half of the bins: about 1 for white error, large for correlated (blotchy) error.
- :func:`tail_over_mean`: the 90-100 % band (G6, METHOD.md 3.11) over the ensemble mean, each
  averaged over the bins: how far the worst tenth of the runs lies above the average run.
- :func:`band_power`: the ESE mean averaged over the low, mid or high third of the bins.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from lterror.ensemble import band_groups
from lterror.errors import InputError

#: bootstrap resamples of every interval (their Monte Carlo error is far below the intervals' width)
RESAMPLES = 2000
#: the low band of :func:`low_high_ratio`: r = 1 ... 8 (r = 0 is DC)
LOW_BINS = slice(1, 9)


@dataclass(frozen=True)
class Measured:
    """A measured value with its bootstrap interval (``low``, ``high``; NaN where there is none)."""

    value: float
    low: float
    high: float
    confidence: float = 0.95

    @property
    def interval(self) -> tuple[float, float] | None:
        return None if not (np.isfinite(self.low) and np.isfinite(self.high)) else (self.low, self.high)


def _spectra(desc) -> np.ndarray:
    spectra = getattr(desc, "ese_runs", None)
    if spectra is None:
        raise InputError(f"descriptor {desc.name!r} has no per-run spectra (ese_runs): it was written by an "
                         "older lterror; analyse its runs again with `lterror analyze`")
    spectra = np.asarray(spectra, dtype=np.float64)
    if spectra.ndim != 2 or spectra.shape[0] < 2 or spectra.shape[1] < 4:
        raise InputError(f"descriptor {desc.name!r}: ese_runs of shape {spectra.shape}; the measures need at "
                         "least 2 runs and 4 bins")
    return spectra


def _low_high(spectra: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per run: mean power over r in [1, 8] and over the upper half of the bins."""
    bins = spectra.shape[-1]
    return spectra[..., LOW_BINS].mean(axis=-1), spectra[..., bins // 2:].mean(axis=-1)


def _indices(n: int, rng: np.random.Generator, resamples: int) -> np.ndarray:
    return rng.integers(0, n, size=(resamples, n))


def _tau_factor(desc, idx: np.ndarray) -> np.ndarray:
    """Per resample, its runs' tau = mean(t_n / spp_n) over the descriptor's tau (METHOD.md 3.4):
    the time normalisation of a resample is measured on its own runs."""
    runs = getattr(desc, "runs", None) or []
    if len(runs) != int(desc.n):
        return np.ones(idx.shape[0])
    tau_n = np.array([float(r["seconds"]) / float(r["spp"]) for r in runs])
    return tau_n[idx].mean(axis=1) / tau_n.mean()


def _interval(estimate: float, replicates: np.ndarray, confidence: float, *, log: bool) -> Measured:
    reps = replicates[np.isfinite(replicates) & ((replicates > 0) if log else True)]
    if reps.size < 0.9 * replicates.size or not np.isfinite(estimate):
        return Measured(float(estimate), float("nan"), float("nan"), confidence)
    alpha = (1.0 - confidence) / 2.0
    x = np.log(reps) if log else reps
    lo, hi = np.quantile(x, [alpha, 1.0 - alpha])
    if log:
        lo, hi = np.exp(lo), np.exp(hi)
    return Measured(float(estimate), float(lo), float(hi), confidence)


def _one(desc, stat: Callable[[np.ndarray, np.ndarray], np.ndarray], *, confidence: float, seed: int,
         resamples: int) -> Measured:
    """``stat(spectra[idx], mse[idx])`` over bootstrap resamples ``idx`` of one descriptor's runs
    (vectorised: the first axis of the arguments is the resample)."""
    spectra = _spectra(desc)
    m = np.asarray(desc.mse_per_run, dtype=np.float64)
    n = spectra.shape[0]
    estimate = float(stat(spectra[None], m[None])[0])
    idx = _indices(n, np.random.default_rng(seed), resamples)
    reps = np.concatenate([stat(spectra[chunk], m[chunk]) for chunk in np.array_split(idx, max(1, resamples // 250))])
    return _interval(estimate, reps, confidence, log=True)


def low_high_ratio(desc, *, confidence: float = 0.95, seed: int = 0, resamples: int = RESAMPLES) -> Measured:
    """The ESE mean's low-to-high-frequency power ratio, with its bootstrap interval.

    ``mean over r in [1, 8] of ese_mean / mean over r >= bins/2 of ese_mean``, i.e. the ratio of
    the two bands' mean powers over runs. White error gives 1 (METHOD.md 3.9: a flat spectrum);
    correlated error (Metropolis chains, a smooth bias of a single run) gives more.
    """
    low, high = _low_high(_spectra(desc))
    return _studentized_log_ratio([(low, high)], confidence=confidence, seed=seed, resamples=resamples)


def _log_ratio_and_se(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """log(mean(low) / mean(high)) over the last axis, and its delta-method standard error from
    the influence values u_n = low_n / mean(low) - high_n / mean(high)."""
    ml, mh = low.mean(axis=-1), high.mean(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = low / ml[..., None] - high / mh[..., None]
        return np.log(ml / mh), u.std(axis=-1, ddof=1) / np.sqrt(low.shape[-1])


def _studentized_log_ratio(parts: list[tuple[np.ndarray, np.ndarray]], *, confidence: float, seed: int,
                           resamples: int, signs: tuple[int, ...] = (1,)) -> Measured:
    """Bootstrap-t interval of ``exp(sum_j sign_j log(mean(low_j) / mean(high_j)))`` over
    independent ensembles ``j`` (each a pair of per-run values, resampled on its own).

    Studentized on the log scale with the delta-method standard error (Efron and Tibshirani, *An
    Introduction to the Bootstrap*, 1993, ch. 12): the percentile interval of the same ratio
    covered 0.80 where one run in three holds a firefly (benchmarks/reproduce_measures.py)."""
    rng = np.random.default_rng(seed)
    est = se2 = 0.0
    t_num = np.zeros(resamples)
    t_se2 = np.zeros(resamples)
    for (low, high), sign in zip(parts, signs):
        lr, se = _log_ratio_and_se(low, high)
        idx = _indices(low.size, rng, resamples)
        lr_b, se_b = _log_ratio_and_se(low[idx], high[idx])
        est, se2 = est + sign * lr, se2 + se ** 2
        t_num += sign * (lr_b - lr)
        t_se2 += se_b ** 2
    value = float(np.exp(est))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = t_num / np.sqrt(t_se2)
    t = t[np.isfinite(t)]
    if t.size < 0.9 * resamples or not np.isfinite(est) or not se2 > 0:
        return Measured(value, float("nan"), float("nan"), confidence)
    alpha = (1.0 - confidence) / 2.0
    t_lo, t_hi = np.quantile(t, [alpha, 1.0 - alpha])
    se = np.sqrt(se2)
    return Measured(value, float(np.exp(est - t_hi * se)), float(np.exp(est - t_lo * se)), confidence)


def _tail_over_mean(spectra: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Per resample: mean over bins of G6 (the runs ranked 90-100 % by m_n) over that of the mean."""
    n = spectra.shape[1]
    lo, hi = band_groups(n)[5]
    if hi <= lo:
        return np.full(spectra.shape[0], np.nan)
    ranks = np.argsort(m, axis=1, kind="stable")[:, lo:hi]
    level = spectra.mean(axis=-1)  # each run's mean power over the bins
    top = np.take_along_axis(level, ranks, axis=1).mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return top / level.mean(axis=1)


def tail_over_mean(desc, *, confidence: float = 0.95, seed: int = 0, resamples: int = RESAMPLES) -> Measured:
    """The 90-100 % band over the ensemble mean, each averaged over the bins, with its interval.

    1 when every run is alike; large when the worst tenth of the runs (outliers: fireflies, stuck
    chains) hold much more error power than the average run. Needs N >= 10 (G6 is empty below).
    """
    if int(desc.n) < 10:
        raise InputError(f"descriptor {desc.name!r} has {desc.n} runs; the 90-100 % band needs at least 10")
    return _one(desc, _tail_over_mean, confidence=confidence, seed=seed, resamples=resamples)


def _band_stat(band: str, bins: int) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    edges = np.linspace(1, bins, 4).round().astype(int)
    parts = {"low": slice(edges[0], edges[1]), "mid": slice(edges[1], edges[2]), "high": slice(edges[2], edges[3])}
    if band not in parts:
        raise ValueError(f"band must be 'low', 'mid' or 'high', not {band!r}")
    part = parts[band]

    def stat(s, _m):
        """Per run (last axis: bins) the band's mean power; over a resample's runs, their mean."""
        per_run = s[..., part].mean(axis=-1)
        return per_run if per_run.ndim == 1 else per_run.mean(axis=-1)

    return stat


def band_power(desc, band: str, *, confidence: float = 0.95, seed: int = 0,
               resamples: int = RESAMPLES, per_sample: bool = False) -> Measured:
    """The ESE mean averaged over the ``"low"``, ``"mid"`` or ``"high"`` third of the bins r >= 1
    (time normalised, METHOD.md 3.4; with ``per_sample`` divided by tau: per sample of the run's
    budget instead of per second), with its interval.

    It is the mean over runs of each run's band power, so its interval is that of a mean of
    independent values (with a reference; without one they are exchangeable through the mean):
    the bootstrap-t interval of :func:`lterror.stats.mean_interval`, whose coverage
    ``benchmarks/coverage.py`` measures for skewed values.
    """
    from lterror.stats import mean_interval

    spectra = _spectra(desc)
    per_run = _band_stat(band, spectra.shape[1])(spectra, None)
    if per_sample:  # per sample, not per second: divided by tau, the timing's noise is out
        per_run = per_run / float(desc.time_per_sample)
        own = per_run
    else:  # the descriptor's tau is itself measured on the runs: for the interval each run is
        # normalised by its own t_n / spp_n, so that the spread of the times is in the values resampled
        own = per_run * _tau_factor(desc, np.arange(per_run.size)[:, None])
    lo, hi = mean_interval(own, confidence=confidence, resamples=resamples, seed=seed)
    return Measured(float(per_run.mean()), float(lo), float(hi), confidence)


def ratio_of_measures(a, b, measure: str, *, confidence: float = 0.95, seed: int = 0,
                      resamples: int = RESAMPLES) -> Measured:
    """``measure(a) / measure(b)`` of two independent descriptors, with a bootstrap interval that
    resamples each descriptor's runs on its own.

    ``measure`` is ``"low_high"`` (:func:`low_high_ratio`), ``"tail"`` (:func:`tail_over_mean`) or
    ``"low"``, ``"mid"``, ``"high"`` (:func:`band_power`; both descriptors need the same bins).
    """
    bins = _spectra(a).shape[1]
    if measure == "low_high":
        return _studentized_log_ratio([_low_high(_spectra(a)), _low_high(_spectra(b))], confidence=confidence,
                                      seed=seed, resamples=resamples, signs=(1, -1))
    if measure in ("low", "mid", "high"):
        if _spectra(b).shape[1] != bins:
            raise InputError(f"{a.name!r} and {b.name!r} have different frequency bins; compare descriptors "
                             "of the same region size")
        stat = _band_stat(measure, bins)
    else:
        stat = {"tail": _tail_over_mean}.get(measure)
        if stat is None:
            raise ValueError(f"measure must be 'low_high', 'tail', 'low', 'mid' or 'high', not {measure!r}")
    rng = np.random.default_rng(seed)
    values, reps = [], []
    for d in (a, b):
        spectra, m = _spectra(d), np.asarray(d.mse_per_run, dtype=np.float64)
        values.append(float(stat(spectra[None], m[None])[0]))
        idx = _indices(spectra.shape[0], rng, resamples)
        r = np.concatenate([stat(spectra[c], m[c]) for c in np.array_split(idx, max(1, resamples // 250))])
        if measure in ("low", "mid", "high"):  # a band's power is time normalised: tau is resampled too
            r = r * _tau_factor(d, idx)
        reps.append(r)
    with np.errstate(divide="ignore", invalid="ignore"):
        return _interval(values[0] / values[1], reps[0] / reps[1], confidence, log=True)
