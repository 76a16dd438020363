"""Statistical checks of the descriptor against the example model's known truth.

Every test uses fixed seeds, so it is deterministic; the false-failure probability stated for each is
the chance that a correct implementation fails with a *random* seed.
"""

from __future__ import annotations

import numpy as np
import pytest

import lterror
from lterror.example import ExampleModel


def _white_runs(n, size, sigma, seed):
    rng = np.random.default_rng(seed)
    return 1.0 + sigma * rng.standard_normal((n, size, size))


def test_white_noise_has_flat_ese_at_parseval_level():
    # N = 200 runs of 32x32 white noise, sigma 0.1, spp = seconds = 1 so tau = 1: every bin's
    # expectation is s^2 sigma^2. Per bin the relative standard error of the mean over 200 runs is
    # at most ~2.5 % (measured over seeds), the tolerance 15 % is > 5 standard errors: false-failure
    # probability < 1e-5 over the 15 bins.
    s, sigma, n = 32, 0.1, 200
    runs = _white_runs(n, s, sigma, seed=11)
    d = lterror.analyze(runs, reference=np.ones((s, s)), spp=1, seconds=1)
    level = s * s * sigma ** 2
    assert d.time_per_sample == 1.0
    np.testing.assert_allclose(d.ese_mean[1:], level, rtol=0.15)
    assert d.ese_mean[1:].mean() == pytest.approx(level, rel=0.02)
    assert d.mse == pytest.approx(sigma ** 2, rel=0.01)  # 200*1024 samples: SE 0.7 % ... 1.4 % is 2 SE
    # the mean over every bin of the ensemble equals the groups' weighted mean
    sizes = np.diff([0, 20, 40, 100, 160, 180, 200])
    np.testing.assert_allclose((sizes[:, None] * d.ese_bands).sum(0) / n, d.ese_mean, rtol=1e-12)


def test_reference_less_ese_is_lower_by_n_minus_1_over_n():
    # N = 4 runs: without a reference the error is about the mean of the runs, whose expected power
    # is (N-1)/N = 0.75 of the white level at every frequency. 50 seeded ensembles, 15 bins each:
    # the average level has a standard error of about 0.6 %; tolerance 3 % (5 SE).
    s, sigma, n = 32, 0.1, 4
    levels = []
    for seed in range(50):
        runs = _white_runs(n, s, sigma, seed=1000 + seed)
        d = lterror.analyze(runs, spp=1, seconds=1)
        levels.append(d.ese_mean[1:].mean())
    assert np.mean(levels) / (s * s * sigma ** 2) == pytest.approx((n - 1) / n, rel=0.03)


@pytest.mark.slow
def test_mse_interval_covers_truth_on_heavy_tailed_runs():
    # Outlier model: on average 0.2 fireflies of amplitude 200 per run, so m_n is heavy-tailed (most
    # runs have none, a few have 1 or 2; skewness ~2.3). N = 64 with the true mean as reference, 200
    # seeded trials: the BCa interval must cover the true per-second mse in >= 90 % of them (nominal
    # 95 %). Coverage measured over other seeds: 95.5 %; with that, fewer than 180 of 200 has a
    # probability of about 1e-4.
    model = ExampleModel(width=32, height=32, outlier_rate=0.2, outlier_amplitude=200.0)
    ref = model.mean_image()
    n, spp, trials = 64, 4, 200
    covered, m_all = 0, []
    for t in range(trials):
        seeds = [t * 1000 + i for i in range(n)]
        runs = np.stack([model.sample(s, spp) for s in seeds])
        secs = [model.run_seconds(s, spp) for s in seeds]
        d = lterror.analyze(runs, reference=ref, spp=spp, seconds=secs, workers=1)
        truth = model.expected_mse(d.time_per_sample)
        lo, hi = d.mse_ci95
        covered += lo <= truth <= hi
        m_all.append(d.mse_per_run / d.time_per_sample)
    m_all = np.concatenate(m_all)
    skew = ((m_all - m_all.mean()) ** 3).mean() / m_all.std() ** 3
    assert skew > 2, f"the model should give heavy-tailed m_n (skewness {skew:.2f})"
    assert covered >= 180, f"95 % interval covered the truth in {covered} of {trials} trials"


def test_proxy_expected_mse_of_combined_render_is_unbiased_without_reference():
    # K = 200 reference-less ensembles of N = 8 runs. The proxy estimate V = sum (Y_n - Ybar)^2 /
    # (N (N-1) s^2) is unbiased for the combined render's expected MSE, mean_p Var_p / N. Its
    # average over K trials must lie within 3 standard errors of the truth (false-failure
    # probability 0.3 %). Dividing by N^2 instead (no N-1 correction) is 12.5 % low, far outside.
    model = ExampleModel(width=32, height=32, white=0.5, lowfreq=0.2)
    n, spp, trials = 8, 4, 200
    truth = model.luminance_variance(spp).mean() / n
    est = []
    for t in range(trials):
        runs = np.stack([model.sample(50_000 + t * 100 + i, spp) for i in range(n)])
        est.append(lterror.analyze(runs, spp=spp, seconds=0.2, workers=1).expected_mse_combined)
    est = np.asarray(est)
    se = est.std(ddof=1) / np.sqrt(trials)
    assert abs(est.mean() - truth) < 3 * se, (est.mean(), truth, se)
    uncorrected = est * (n - 1) / n
    assert abs(uncorrected.mean() - truth) > 3 * se, "the test must be able to see a missing N-1"


def test_bias_is_estimated_with_a_wrong_reference():
    # A reference darker by 0.05 everywhere: bias2 ~ 0.05^2, the variance part unchanged.
    model = ExampleModel(width=32, height=32, lowfreq=0.0)
    runs = np.stack([model.sample(s, 16) for s in range(64)])
    good = lterror.analyze(runs, reference=model.mean_image(), spp=16, seconds=0.8)
    off = lterror.analyze(runs, reference=model.mean_image() - 0.05, spp=16, seconds=0.8)
    assert off.bias2 == pytest.approx(0.05 ** 2, rel=0.05)
    assert abs(good.bias2) < 0.05 * off.bias2
    assert off.expected_mse_combined == pytest.approx(off.variance_combined + off.bias2)
    assert off.variance_combined == pytest.approx(good.variance_combined, rel=1e-9)
