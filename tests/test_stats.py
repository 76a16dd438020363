"""lterror's BCa bootstrap against scipy.stats.bootstrap (an external implementation)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import bootstrap

from lterror.stats import bca_interval


def test_bca_mean_interval_matches_scipy():
    # skewed sample (lognormal, like per-run MSEs with outliers); with 20000 resamples both
    # implementations' Monte Carlo error on the interval ends is below 1 %; tolerance 3 %.
    x = np.random.default_rng(4).lognormal(0.0, 1.2, size=64)
    _, lo, hi = bca_interval([x], lambda m: m, resamples=20000, seed=1)
    ref = bootstrap((x,), np.mean, method="BCa", n_resamples=20000, rng=np.random.default_rng(2)).confidence_interval
    assert lo == pytest.approx(ref.low, rel=0.03) and hi == pytest.approx(ref.high, rel=0.03)
    assert lo < x.mean() < hi


def test_bca_ratio_interval_matches_scipy_two_sample():
    rng = np.random.default_rng(5)
    a, b = rng.lognormal(0.0, 1.0, 50), rng.lognormal(0.5, 1.0, 60)
    est, lo, hi = bca_interval([a, b], np.divide, resamples=20000, seed=3)
    ref = bootstrap((a, b), lambda x, y, axis=-1: x.mean(axis) / y.mean(axis), method="BCa",
                    n_resamples=20000, rng=np.random.default_rng(4)).confidence_interval
    assert est == pytest.approx(a.mean() / b.mean())
    assert lo == pytest.approx(ref.low, rel=0.03) and hi == pytest.approx(ref.high, rel=0.03)


def test_degenerate_samples():
    assert bca_interval([np.ones(5)], lambda m: m) == (1.0, 1.0, 1.0)
    with pytest.raises(ValueError):
        bca_interval([np.ones(1)], lambda m: m)
