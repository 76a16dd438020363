"""Bootstrap intervals for functions of the means of independent samples of runs.

Both intervals lterror reports are of this kind: ``mse`` (the mean of one ensemble's per-run MSEs
``m_n``) and the equal-time ratio of two algorithms' ``mse``. Per-run MSEs are right-skewed
(MLT-type algorithms: most runs good, a few terrible), where percentile or normal-theory intervals
cover too rarely; the bias-corrected and accelerated (BCa) bootstrap (Efron, "Better bootstrap
confidence intervals", JASA 1987) corrects for bias and skew. The normal quantiles come from the
standard library, which keeps ``scipy.stats`` (a second of import time) off the analysis path.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from statistics import NormalDist
from typing import Callable, Sequence

import numpy as np

_NORMAL = NormalDist()


def bca_interval(samples: Sequence[np.ndarray], statistic: Callable[..., np.ndarray], *,
                 confidence: float = 0.95, resamples: int = 9999, seed: int = 0) -> tuple[float, float, float]:
    """BCa bootstrap interval for ``statistic(mean(samples[0]), mean(samples[1]), ...)``.

    Each sample is resampled with replacement independently of the others. The bias correction is
    ``z0 = Phi^-1(share of bootstrap values below the estimate)`` (ties count half); the
    acceleration ``a = sum u^3 / (6 (sum u^2)^1.5)`` uses the jackknife influence ``u`` of every
    element of every sample; the interval is the bootstrap quantiles at
    ``Phi(z0 + (z0 + z) / (1 - a (z0 + z)))`` for ``z = Phi^-1(alpha/2), Phi^-1(1 - alpha/2)``.

    Parameters
    ----------
    samples : sequence of array_like
        Independent samples (at least 2 elements each), e.g. per-run MSEs.
    statistic : callable
        Vectorised function of the samples' means, one array argument per sample.
    confidence : float, optional
        Nominal coverage.
    resamples : int, optional
        Number of bootstrap resamples.
    seed : int, optional
        Seed of the resampling, so that results are reproducible.

    Returns
    -------
    (estimate, low, high) : tuple of float
        ``low`` and ``high`` are NaN where the statistic is undefined on every resample.
    """
    xs = [np.asarray(x, dtype=np.float64) for x in samples]
    if any(x.size < 2 for x in xs):
        raise ValueError(f"bca_interval: every sample needs at least 2 elements (got sizes {[x.size for x in xs]})")
    means = [x.mean() for x in xs]
    with np.errstate(divide="ignore", invalid="ignore"):
        estimate = float(statistic(*means))
    if not np.isfinite(estimate):
        return estimate, float("nan"), float("nan")
    if all(np.ptp(x) == 0 for x in xs):
        return estimate, estimate, estimate
    rng = np.random.default_rng(seed)
    boot = np.empty(resamples)
    chunk = max(1, 2_000_000 // max(x.size for x in xs))  # bounded memory for N in the thousands
    for start in range(0, resamples, chunk):
        k = min(chunk, resamples - start)
        resampled = [x[rng.integers(0, x.size, (k, x.size))].mean(axis=1) for x in xs]
        with np.errstate(divide="ignore", invalid="ignore"):
            boot[start:start + k] = statistic(*resampled)
    boot = boot[np.isfinite(boot)]
    if boot.size == 0:
        return estimate, float("nan"), float("nan")
    frac = (np.count_nonzero(boot < estimate) + 0.5 * np.count_nonzero(boot == estimate)) / boot.size
    z0 = _NORMAL.inv_cdf(float(np.clip(frac, 1.0 / boot.size, 1.0 - 1.0 / boot.size)))
    influence = []
    for i, x in enumerate(xs):
        loo = (x.sum() - x) / (x.size - 1)  # leave-one-out means of sample i
        args = [loo if j == i else np.full(x.size, means[j]) for j in range(len(xs))]
        with np.errstate(divide="ignore", invalid="ignore"):
            jack = statistic(*args)
        influence.append((x.size - 1) * (jack.mean() - jack) / x.size)
    num = sum(float(np.sum(u ** 3)) for u in influence)
    den = sum(float(np.sum(u ** 2)) for u in influence)
    acc = num / (6.0 * den ** 1.5) if den > 0 and np.isfinite(num) else 0.0
    alpha = (1.0 - confidence) / 2.0
    qs = []
    for z in (_NORMAL.inv_cdf(alpha), _NORMAL.inv_cdf(1.0 - alpha)):
        qs.append(float(np.clip(_NORMAL.cdf(z0 + (z0 + z) / (1.0 - acc * (z0 + z))), 0.0, 1.0)))
    low, high = np.quantile(boot, qs)
    return estimate, float(low), float(high)


def _resampled_moments(x: np.ndarray, rng: np.random.Generator, resamples: int):
    """Means and standard errors of ``resamples`` bootstrap resamples of ``x``, in chunks of about
    65536 drawn values whatever N (0.5 MB of indices, and as much of values: they stay in cache and
    are reused, where chunks of 16 MB were fresh memory each: 66 against 133 ms at N = 4000). The
    draws are one stream whatever the chunks, so the numbers do not depend on them."""
    n = x.size
    means = np.empty(resamples)
    ses = np.empty(resamples)
    chunk = max(1, 65536 // n)
    for start in range(0, resamples, chunk):
        k = min(chunk, resamples - start)
        xb = x[rng.integers(0, n, (k, n))]
        m = xb.sum(axis=1) / n
        xb -= m[:, None]  # centred in place: the sum of squares is one pass (std makes four)
        means[start:start + k] = m
        ses[start:start + k] = np.sqrt(np.einsum("ij,ij->i", xb, xb) / (n - 1)) / np.sqrt(n)
    return means, ses


def mean_interval(x: np.ndarray, *, confidence: float = 0.95, resamples: int = 4000,
                  seed: int = 0) -> tuple[float, float]:
    """Studentized bootstrap (bootstrap-t) interval for the mean of independent values.

    With ``se = s / sqrt(N)`` and the bootstrap distribution of ``t* = (mean* - mean) / se*``, the
    interval is ``[mean - t*_(1-alpha/2) se, mean - t*_(alpha/2) se]`` (Efron and Tibshirani, *An
    Introduction to the Bootstrap*, 1993, ch. 12; Hall, *The Bootstrap and Edgeworth Expansion*,
    1992). It is second-order accurate like BCa, but where per-run MSEs are right-skewed and
    heavy-tailed its upper end reaches further: measured in ``benchmarks/coverage.py``
    (``docs/statistics.md``), it covers the mean of lognormal sigma = 1 values 0.93 of the time at
    N = 48 where BCa covers 0.91. The lower end is clipped at 0 (an MSE is not negative). With
    N < 4 values, where a bootstrap has almost nothing to resample (at N = 2 every resample is one
    of the values twice or both), it is Student's t interval (:func:`mean_interval_method`).

    Parameters
    ----------
    x : array_like
        The values (at least 2), e.g. the per-run MSEs ``m_n``.
    confidence : float, optional
        Nominal coverage.
    resamples : int, optional
        Bootstrap resamples; the interval's Monte Carlo error shrinks as ``1/sqrt(resamples)``.
    seed : int, optional
        Seed of the resampling, so that results are reproducible.

    Returns
    -------
    (low, high) : tuple of float
    """
    x = np.asarray(x, dtype=np.float64).ravel()
    if x.size < 2:
        raise ValueError(f"mean_interval: needs at least 2 values (got {x.size})")
    mean = float(x.mean())
    se = float(x.std(ddof=1) / np.sqrt(x.size))
    if se == 0.0:
        return mean, mean
    if mean_interval_method(x.size) == "student-t":
        from scipy.stats import t as student_t  # only here: scipy's import costs a second

        half = float(student_t.ppf(0.5 + confidence / 2.0, x.size - 1)) * se
        return max(0.0, mean - half), mean + half
    means, ses = _resampled_moments(x, np.random.default_rng(seed), resamples)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (means - mean) / ses
    t = t[np.isfinite(t)]  # a resample of one repeated value has no spread
    alpha = (1.0 - confidence) / 2.0
    t_low, t_high = np.quantile(t, [alpha, 1.0 - alpha])
    return max(0.0, mean - float(t_high) * se), mean - float(t_low) * se


def mean_interval_method(n: int) -> str:
    """The method :func:`mean_interval` uses for ``n`` values: ``"student-t"`` below 4 (measured: at
    N = 2 and 3 it covers 0.95 of normal and 0.88 / 0.86 of lognormal sigma = 1 means where the
    bootstrap-t covers 0 and 0.86 / 0.80), else ``"bootstrap-t"``."""
    return "student-t" if n < 4 else "bootstrap-t"


def simultaneous_ratio_intervals(samples: Sequence[np.ndarray], *, confidence: float = 0.95,
                                 resamples: int = 4000, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Ratios of means of K independent samples with intervals that hold together for all pairs.

    For the log ratio of two means the studentized statistic is
    ``t_ij = (log(r*_ij) - log(r_ij)) / se*_ij`` with ``se_ij^2 = se_i^2 + se_j^2`` and ``se_k`` the
    relative standard error of mean k (``s_k / (sqrt(N_k) mean_k)``, the delta method). Each sample
    is resampled independently; the bootstrap distribution of the largest ``|t_ij|`` over all
    ``K (K - 1) / 2`` pairs gives the critical value ``q`` (the max-t method of simultaneous
    inference, e.g. Westfall and Young, *Resampling-Based Multiple Testing*, 1993), and every
    interval is ``r_ij exp(+- q se_ij)``. So the chance that *any* interval misses its true ratio is
    about ``1 - confidence`` whatever K, and the intervals agree with the verdicts read from them
    (a ratio differs from 1 where its interval excludes 1). At K = 2 this is the symmetric
    bootstrap-t interval of the ratio.

    Parameters
    ----------
    samples : sequence of array_like
        K >= 2 independent samples of positive values (at least 2 each), e.g. per-run MSEs.
    confidence, resamples, seed
        As in :func:`mean_interval`.

    Returns
    -------
    (ratio, low, high, q)
        ``K x K`` arrays: ``ratio[i, j] = mean_i / mean_j`` and its simultaneous interval (1 on the
        diagonal), and the critical value ``q``.
    """
    xs = [np.asarray(x, dtype=np.float64).ravel() for x in samples]
    if len(xs) < 2 or any(x.size < 2 for x in xs):
        raise ValueError("simultaneous_ratio_intervals: needs at least 2 samples of at least 2 values "
                         f"(got sizes {[x.size for x in xs]})")
    means = np.array([x.mean() for x in xs])
    if not np.all(means > 0):
        raise ValueError("simultaneous_ratio_intervals: every sample's mean must be positive")
    rel_se = np.array([x.std(ddof=1) / np.sqrt(x.size) for x in xs]) / means
    rng = np.random.default_rng(seed)
    log_means = np.empty((len(xs), resamples))
    rel_ses = np.empty((len(xs), resamples))
    for k, x in enumerate(xs):
        m, s = _resampled_moments(x, rng, resamples)
        with np.errstate(divide="ignore", invalid="ignore"):
            log_means[k], rel_ses[k] = np.log(m), s / m
    i, j = np.triu_indices(len(xs), 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((log_means[i] - log_means[j]) - (np.log(means[i]) - np.log(means[j]))[:, None]) \
            / np.sqrt(rel_ses[i] ** 2 + rel_ses[j] ** 2)
    t = np.abs(t)
    t[~np.isfinite(t)] = np.inf if np.all(rel_se > 0) else 0.0  # degenerate resamples count as misses
    q = float(np.quantile(t.max(axis=0), confidence))
    ratio = means[:, None] / means[None, :]
    se = np.sqrt(rel_se[:, None] ** 2 + rel_se[None, :] ** 2)
    return ratio, ratio * np.exp(-q * se), ratio * np.exp(q * se), q


def ratio_interval_t(a: np.ndarray, b: np.ndarray, *, confidence: float = 0.95, resamples: int = 4000,
                     seed: int = 0) -> tuple[float, float, float]:
    """``mean(a) / mean(b)`` with its bootstrap-t interval (:func:`simultaneous_ratio_intervals`, K = 2)."""
    ratio, low, high, _ = simultaneous_ratio_intervals([a, b], confidence=confidence, resamples=resamples,
                                                       seed=seed)
    return float(ratio[0, 1]), float(low[0, 1]), float(high[0, 1])


@dataclass(frozen=True)
class TailIndex:
    """Hill's estimate of the upper tail index of a sample (:func:`tail_index`).

    ``alpha`` is the exponent of a power-law tail ``P(X > x) ~ x**-alpha`` fitted to the ``k``
    largest values; ``alpha_se`` its standard error ``alpha / sqrt(k)``. ``heavy`` is True when
    ``alpha < 2``: the variance of the values may be infinite, so that no interval built from the
    sample's spread can be trusted; the 90-100 % band of the ESE and the largest values are then the
    honest summary. Its false-alarm and detection rates are measured in ``benchmarks/coverage.py``.
    """

    alpha: float
    alpha_se: float
    k: int
    heavy: bool


#: below this tail index the values' variance may be infinite (a power law with alpha <= 2 has none)
HEAVY_TAIL_ALPHA = 2.0


def tail_index(x: np.ndarray) -> TailIndex | None:
    """Hill's estimator of the upper tail index on the ``k = max(5, round(sqrt(N)))`` largest values.

    ``alpha = 1 / (mean_{i <= k} log x_(i) - log x_(k+1))`` with ``x_(1) >= x_(2) >= ...`` (Hill,
    "A simple general approach to inference about the tail of a distribution", Annals of
    Statistics 1975); ``k`` grows as the square root of N, the usual compromise between the
    estimator's variance (``alpha**2 / k``) and its bias where the tail is not yet a power law.

    Returns
    -------
    TailIndex or None
        None when there are fewer than ``k + 1 = 6`` positive values (no estimate).
    """
    x = np.asarray(x, dtype=np.float64).ravel()
    x = np.sort(x[np.isfinite(x) & (x > 0)])[::-1]
    k = max(5, int(round(np.sqrt(x.size))))
    if x.size < k + 1:
        return None
    spread = float(np.mean(np.log(x[:k])) - np.log(x[k]))
    alpha = float("inf") if spread <= 0 else 1.0 / spread
    return TailIndex(alpha=alpha, alpha_se=float(alpha / np.sqrt(k)), k=k, heavy=bool(alpha < HEAVY_TAIL_ALPHA))


def column_mean_intervals(x: np.ndarray, *, confidence: float = 0.95, resamples: int = 1000,
                          seed: int = 0) -> np.ndarray:
    """Bootstrap-t intervals of the mean of every column of ``x`` (rows: independent runs).

    The rows are resampled together (one count vector per resample: how often each row is among
    ``N`` rows drawn with replacement, the multinomial ``(N, 1/N)``), so the intervals are those of
    a curve's points, e.g. the ESE mean per frequency; each column's interval is the studentized
    one of :func:`mean_interval`, clipped at 0 below.

    Returns
    -------
    numpy.ndarray
        ``2 x columns``: low and high.
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    if n < 2:
        raise ValueError(f"column_mean_intervals: needs at least 2 rows (got {n})")
    mean = x.mean(axis=0)
    se = x.std(axis=0, ddof=1) / np.sqrt(n)
    rng = np.random.default_rng(seed)
    squares = x * x
    m1 = np.empty((resamples, x.shape[1]))
    m2 = np.empty_like(m1)
    # the counts from drawn row indices, one bincount per resample, in chunks whose indices and
    # counts stay in cache: numpy's multinomial draws N binomials one after another per resample
    # (measured at N = 4000: 0.33 s against 0.017 s); same distribution, another random stream
    chunk = max(1, min(resamples, (1 << 18) // n))
    counts = np.empty((chunk, n))
    for start in range(0, resamples, chunk):
        k = min(chunk, resamples - start)
        rows = rng.integers(0, n, size=(k, n))
        for r in range(k):
            counts[r] = np.bincount(rows[r], minlength=n)
        np.matmul(counts[:k], x, out=m1[start:start + k])
        np.matmul(counts[:k], squares, out=m2[start:start + k])
    m1 /= n
    m2 /= n
    se_b = np.sqrt(np.maximum(m2 - m1 * m1, 0.0) * (n / (n - 1)) / n)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (m1 - mean) / se_b
    t[~np.isfinite(t)] = np.nan
    alpha = (1.0 - confidence) / 2.0
    if np.isnan(t).any():
        with warnings.catch_warnings():  # a constant column (no spread in any resample) is all NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            t_low, t_high = np.nanquantile(t, [alpha, 1.0 - alpha], axis=0)
    else:  # the same quantiles, without nanquantile's copies
        t_low, t_high = np.quantile(t, [alpha, 1.0 - alpha], axis=0)
    t_low, t_high = np.nan_to_num(t_low), np.nan_to_num(t_high)
    low = np.where(se > 0, np.maximum(mean - t_high * se, 0.0), mean)
    high = np.where(se > 0, mean - t_low * se, mean)
    return np.stack([low, high])


def refless_factor(spp: np.ndarray) -> float:
    """``E[mse] / (tau sigma^2)`` without a reference: ``1 - 2/N + mean(spp) mean(1/spp) / N``.

    With the mean of the N runs as the reference, each run's error is measured against a mean that
    holds that run (METHOD.md section 4): ``(N - 1) / N`` for equal budgets, lower when budgets
    differ. Dividing mse by it gives an estimate of ``tau sigma^2`` comparable across N and budgets.
    """
    spp = np.asarray(spp, dtype=np.float64)
    n = spp.size
    return float(1.0 - 2.0 / n + spp.mean() * np.mean(1.0 / spp) / n)
