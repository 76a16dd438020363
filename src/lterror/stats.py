"""Bootstrap intervals for functions of the means of independent samples of runs.

Both intervals lterror reports are of this kind: ``mse`` (the mean of one ensemble's per-run MSEs
``m_n``) and the equal-time ratio of two algorithms' ``mse``. Per-run MSEs are right-skewed
(MLT-type algorithms: most runs good, a few terrible), where percentile or normal-theory intervals
cover too rarely; the bias-corrected and accelerated (BCa) bootstrap (Efron, "Better bootstrap
confidence intervals", JASA 1987) corrects for bias and skew. The normal quantiles come from the
standard library, which keeps ``scipy.stats`` (a second of import time) off the analysis path.
"""

from __future__ import annotations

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
