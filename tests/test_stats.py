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


# -- issue 12: the intervals and diagnostics whose levels benchmarks/coverage.py measures ----------

from lterror.stats import (column_mean_intervals, mean_interval, refless_factor,  # noqa: E402
                           simultaneous_ratio_intervals, tail_index)


def test_mean_interval_is_the_t_interval_for_large_normal_samples():
    from scipy.stats import t

    x = np.random.default_rng(7).normal(5.0, 1.0, 2000)
    lo, hi = mean_interval(x, resamples=4000, seed=1)
    half = t.ppf(0.975, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size)
    assert lo == pytest.approx(x.mean() - half, rel=0.002) and hi == pytest.approx(x.mean() + half, rel=0.002)


def test_mean_interval_coverage_in_two_cells():
    """Two cells of the coverage table, 400 replicates each. Measured in the benchmark (1000
    replicates): normal N = 20 0.95, lognormal sigma 1 N = 48 0.93. False failure: coverage below
    0.89 when it is 0.93 is 3.3 standard errors (0.013) away, probability about 5e-4 per cell."""
    rng = np.random.default_rng(12)
    for kind, n in (("normal", 20), ("lognormal", 48)):
        hits = 0
        for r in range(400):
            x = rng.normal(1.0, 0.25, n) if kind == "normal" else rng.lognormal(-0.5, 1.0, n)
            lo, hi = mean_interval(x, resamples=1000, seed=r)
            hits += lo <= 1.0 <= hi
        assert hits / 400 >= 0.89, f"{kind} N = {n}: coverage {hits / 400}"


def test_family_wise_rate_of_identical_algorithms():
    """K = 5 identical algorithms (lognormal sigma 0.5, N = 48), 200 scenes: the chance of any
    'lower error' verdict, 0.05 in the benchmark (0.14 with lterror 0.1's Bonferroni against the
    data's best). False failure: more than 22 of 200 when the rate is 0.05 (mean 10, sd 3.1) has
    probability about 1e-4."""
    rng = np.random.default_rng(5)
    wrong = 0
    for r in range(200):
        _, low, high, _ = simultaneous_ratio_intervals([rng.lognormal(0, 0.5, 48) for _ in range(5)],
                                                       resamples=1000, seed=r)
        wrong += bool(np.any((low > 1) | (high < 1)))
    assert wrong <= 22, wrong


def test_simultaneous_intervals_are_consistent():
    rng = np.random.default_rng(2)
    xs = [rng.lognormal(0, 0.5, 30) * s for s in (1.0, 2.0, 1.1)]
    ratio, low, high, q = simultaneous_ratio_intervals(xs, seed=3)
    assert q > 1.96  # three pairs together need more than one pair's 95 % quantile
    np.testing.assert_allclose(ratio * ratio.T, 1.0)
    np.testing.assert_allclose(low * high.T, 1.0)  # the interval of b/a is the inverse of a/b's
    assert np.all(low <= ratio) and np.all(ratio <= high)
    assert high[0, 1] < 1  # 1 against 2: a clear difference


def test_tail_index_of_a_pareto_sample_and_its_flag():
    x = np.random.default_rng(9).pareto(3.0, 40000) + 1.0  # alpha = 3, k = 200: se 0.21
    t = tail_index(x)
    assert t.k == 200 and t.alpha == pytest.approx(3.0, rel=0.2) and not t.heavy
    assert tail_index(np.random.default_rng(1).pareto(1.2, 400) + 1.0).heavy
    assert tail_index(np.ones(5)) is None


def test_column_mean_intervals_bracket_the_means():
    x = np.random.default_rng(4).gamma(2.0, 1.0, (64, 5))
    x[:, 4] = 3.0  # a constant column
    lo, hi = column_mean_intervals(x)
    m = x.mean(axis=0)
    assert np.all(lo[:4] < m[:4]) and np.all(m[:4] < hi[:4]) and lo[4] == hi[4] == 3.0


def test_reference_less_mse_is_low_by_the_factor_for_mixed_budgets():
    """METHOD.md section 4: E[mse] = tau sigma^2 (1 - 2/N + mean(spp) mean(1/spp) / N), here with
    budgets 1 and 16 (f = 1.42, far from the equal-budget (N - 1) / N = 0.83) on the example model
    (white noise only, so sigma^2 is exact). 200 ensembles: standard error of the mean ratio about
    0.012; tolerance 0.05 (4 standard errors: false failure about 6e-5)."""
    import lterror
    from lterror.example import ExampleModel

    model = ExampleModel(width=8, height=8, lowfreq=0.0, outlier_rate=0.0)
    spp = np.array([1, 1, 1, 16, 16, 16])
    assert refless_factor(np.full(6, 4)) == pytest.approx(5 / 6)
    rng = np.random.default_rng(0)
    ratios = []
    for _ in range(200):
        seeds = rng.integers(0, 2**31, spp.size)
        d = lterror.analyze([model.sample(int(s), int(p)) for s, p in zip(seeds, spp)], spp=spp,
                            seconds=0.05 * spp, region="full", workers=1)
        assert d.refless_factor == pytest.approx(refless_factor(spp))
        assert d.mse_corrected == pytest.approx(d.mse / d.refless_factor)
        ratios.append(d.mse / model.expected_mse(d.time_per_sample))
    assert np.mean(ratios) == pytest.approx(refless_factor(spp), abs=0.05)
