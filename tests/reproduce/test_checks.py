"""Each finding's check fed synthetic descriptors that pass and that fail (issue 19), so that no
check can pass vacuously. The ensembles come from the example model (lterror.example) with fixed
seeds; each assertion's margin is stated where it is not obvious."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import lterror
from lterror.example import ExampleModel
from lterror.reproduce import checks
from lterror.reproduce.checks import FAIL, MEASURED, NOT_CHECKED, PASS
from lterror.reproduce.measures import band_power, low_high_ratio, ratio_of_measures, tail_over_mean

SIZE = 32
WHITE = ExampleModel(width=SIZE, height=SIZE, white=0.5, lowfreq=0.0)
BLOTCHY = ExampleModel(width=SIZE, height=SIZE, white=0.5, lowfreq=0.6)
FIREFLIES = ExampleModel(width=SIZE, height=SIZE, white=0.5, lowfreq=0.0, outlier_rate=0.3, outlier_amplitude=300)


def _ensemble(model, n, *, name, seed=1, spp=4, offset=0.0, reference=True):
    runs = [model.sample(seed * 10_000 + i, spp) + offset for i in range(n)]
    secs = [model.run_seconds(seed * 10_000 + i, spp) for i in range(n)]
    return lterror.analyze(runs, reference=model.mean_image() if reference else None, spp=spp, seconds=secs,
                           name=name)


@pytest.fixture(scope="module")
def white():
    return _ensemble(WHITE, 40, name="pt")


@pytest.fixture(scope="module")
def blotchy():
    return _ensemble(BLOTCHY, 40, name="mlt", seed=2)


def test_measures_agree_with_their_definitions(white):
    s = white.ese_runs
    m = low_high_ratio(white)
    assert m.value == pytest.approx(s[:, 1:9].mean() / s[:, 8:].mean(), rel=1e-12)
    assert m.low < m.value < m.high
    # G6 of N = 40: ranks 37-40 by m_n
    top = np.argsort(white.mse_per_run, kind="stable")[36:]
    assert tail_over_mean(white).value == pytest.approx(s[top].mean() / s.mean(), rel=1e-12)
    b = band_power(white, "low")
    assert b.value == pytest.approx(s[:, 1:6].mean(), rel=1e-12) and b.low < b.value < b.high
    assert ratio_of_measures(white, white, "low_high").value == pytest.approx(1.0)


def test_flat_passes_white_error_and_fails_blotches(white, blotchy):
    # white error: the ratio's expectation is 1 (measured 0.9-1.1 over seeds, interval +-0.1);
    # blotches of 0.6 against white 0.5 put ~50x the power in r <= 4
    assert checks.is_flat("e", "s", white).verdict == PASS
    f = checks.is_flat("e", "s", blotchy)
    assert f.verdict == FAIL and f.measured > 3


def test_low_frequency_gain_and_its_reverse(white, blotchy):
    assert checks.more_low_frequency("e", "s", blotchy, white).verdict == PASS
    assert checks.more_low_frequency("e", "s", white, blotchy).verdict == FAIL


def test_wider_tail_sees_fireflies():
    fire = _ensemble(FIREFLIES, 40, name="mlt", seed=3)
    plain = _ensemble(WHITE, 40, name="pt", seed=4)
    # a firefly of 300/sqrt(4) in a 32^2 run carries ~10x a run's white-noise energy, in 3 of 10 runs
    assert checks.wider_tail("e", "s", fire, plain).verdict == PASS
    assert checks.wider_tail("e", "s", plain, fire).verdict == FAIL


def test_means_agree_and_an_offset_that_does_not(white):
    from lterror.report.compare import agreement_notes, image_mean_z

    other = _ensemble(WHITE, 40, name="other", seed=5)
    assert checks.means_agree("e", "s", other, white).verdict == PASS
    biased = _ensemble(WHITE, 40, name="biased", seed=6, offset=0.3)
    f = checks.means_agree("e", "s", biased, white)
    assert f.verdict == FAIL and f.measured > 0.9
    reported = checks.means_agree("e", "s", biased, white, disagreement_is_finding=True)
    assert reported.verdict == MEASURED and "not compared" in reported.note
    # a bias of 2 % of the image mean: per pixel within the noise (few pixels differ), but the
    # image mean over 1024 pixels and 40 runs sees it at about 10 standard errors
    slight = _ensemble(WHITE, 40, name="slight", seed=7, offset=0.02 * float(WHITE.mean_image().mean()))
    f = checks.means_agree("e", "s", slight, white)
    assert f.measured < 0.25 and f.verdict == FAIL and abs(image_mean_z(slight, white)) > 4.5
    assert abs(image_mean_z(other, white)) < 3  # two unbiased ensembles: |z| > 3 once in 370
    # the report says so too (its agreement notes)
    (note,) = agreement_notes([slight, white])
    assert "image means of slight and pt differ by" in note and agreement_notes([other, white]) == []


def test_large_steps_ordered_at_and_below_the_run_threshold():
    by_rate = {0.5: _ensemble(ExampleModel(width=SIZE, height=SIZE, lowfreq=0.1), 50, name="0.5", seed=7),
               0.05: _ensemble(ExampleModel(width=SIZE, height=SIZE, lowfreq=0.4), 50, name="0.05", seed=8),
               0.0: _ensemble(ExampleModel(width=SIZE, height=SIZE, lowfreq=1.2), 50, name="0", seed=9)}
    assert [f.verdict for f in checks.large_steps_ordered("e", by_rate)] == [PASS, PASS]
    swapped = {0.5: by_rate[0.05], 0.05: by_rate[0.5], 0.0: by_rate[0.0]}
    assert [f.verdict for f in checks.large_steps_ordered("e", swapped)] == [FAIL, PASS]
    # below 50 runs: neighbours are only measured, the extremes checked on their value
    few = {r: dataclasses.replace(d, n=19) for r, d in by_rate.items()}
    got = checks.large_steps_ordered("e", few)
    assert [f.verdict for f in got] == [MEASURED, MEASURED, PASS]
    reversed_ = {0.5: few[0.0], 0.05: few[0.05], 0.0: few[0.5]}
    assert checks.large_steps_ordered("e", reversed_)[-1].verdict == FAIL


def test_stable_at_small_n_passes_a_prefix_and_fails_another_ensemble(white):
    small = _ensemble(WHITE, 10, name="pt (first 10)")  # the same seeds: the first 10 runs of `white`
    assert [f.verdict for f in checks.stable_at_small_n("e", small, white)] == [PASS] * 4
    louder = _ensemble(ExampleModel(width=SIZE, height=SIZE, white=1.0, lowfreq=0.0), 40, name="louder")
    assert [f.verdict for f in checks.stable_at_small_n("e", small, louder)] == [FAIL] * 4


def test_tails_settle_reports_the_spread_at_each_n():
    ds = [_ensemble(FIREFLIES, n, name=f"n{n}", seed=11) for n in (10, 80)]
    rows = checks.tails_settle("e", ds)
    assert [r.verdict for r in rows] == [MEASURED, MEASURED] and all(r.measured > 0 for r in rows)
    assert rows[0].measured == pytest.approx(checks.tail_spread(ds[0]))


def test_integrand_proxy_band():
    from lterror.report.mse_vs_n import integrand_curves

    c = integrand_curves(runs=1000, samples=10000, seed=1)
    assert [f.verdict for f in checks.integrand_proxy("e", c, (100, 1000))] == [PASS, PASS]
    off = dataclasses.replace(c, proxy=c.proxy * 2.0)
    assert [f.verdict for f in checks.integrand_proxy("e", off, (100, 1000))] == [FAIL, FAIL]


def test_lower_total_error_at_equal_spp(white):
    quieter = _ensemble(ExampleModel(width=SIZE, height=SIZE, white=0.25, lowfreq=0.0), 40, name="ld", seed=12)
    assert checks.lower_total_error("e", "s", quieter, white).verdict == PASS
    assert checks.lower_total_error("e", "s", white, quieter).verdict == FAIL


def test_convergence_ratio_of_unbiased_monte_carlo_is_one():
    short = _ensemble(BLOTCHY, 30, name="T", seed=13, spp=4)
    long = _ensemble(BLOTCHY, 30, name="16T", seed=14, spp=64)
    rows = checks.convergence_ratio("e", "s", short, long, factor=16.0)
    assert [r.verdict for r in rows] == [MEASURED] * 3
    for r in rows:  # error variance falls exactly as 1/spp in the model: the ratio's interval holds 1
        assert r.interval[0] < 1.0 < r.interval[1], r
    # a bias that does not fall with time (a step of 0.1 over the left half: its power is at low
    # frequencies, ~1/r^2) lifts the long runs' time-normalised low band 16-fold times its share
    step = np.zeros((SIZE, SIZE, 1))
    step[:, : SIZE // 2] = 0.1
    biased = _ensemble(BLOTCHY, 30, name="16T biased", seed=14, spp=64, offset=step)
    low, mid, high = checks.convergence_ratio("e", "s", short, biased, factor=16.0)
    assert low.interval[0] > 2 and low.measured > high.measured


def test_findings_serialise_without_nan():
    f = checks.Finding("e", "x", float("nan"), (float("nan"), 1.0), "t", NOT_CHECKED)
    assert f.as_json()["measured"] is None and f.as_json()["interval"] == [None, 1.0]


def test_wins_somewhere_is_the_winner_maps_share():
    """A has a quarter of B's variance in the left half of the image and the same in the right:
    the share where A wins is about a half (the winner map's power at N = 40 for a 4x ratio is
    near 1), B wins nowhere."""
    rng = np.random.default_rng(5)
    sd_a = np.ones((32, 32))
    sd_a[:, :16] = 0.5
    truth = np.full((32, 32), 1.0)
    a = lterror.analyze([truth + rng.normal(0, 1, (32, 32)) * sd_a for _ in range(40)], reference=truth, spp=1,
                        seconds=1.0, name="a")
    b = lterror.analyze([truth + rng.normal(0, 1, (32, 32)) for _ in range(40)], reference=truth, spp=1, seconds=1.0,
                        name="b")
    f = checks.wins_somewhere("e", "s", a, b)
    # with false discoveries held at 5 % of the discoveries, B "wins" a pixel or two at most
    assert f.verdict == MEASURED and 0.4 < f.measured <= 0.5 and f.note in ("b wins 0.0%", "b wins 0.1%", "b wins 0.2%")


def test_blotchiest_tile_is_located():
    rng = np.random.default_rng(6)
    truth = np.full((32, 32), 1.0)
    runs_a, runs_b = [], []
    for _ in range(20):
        blotch = np.zeros((32, 32))
        blotch[24:, 24:] = rng.normal(0, 2.0)  # one correlated tile (bottom right of 4 x 4)
        runs_a.append(truth + rng.normal(0, 0.3, (32, 32)) + blotch)
        runs_b.append(truth + rng.normal(0, 0.3, (32, 32)))
    a = lterror.analyze(runs_a, reference=truth, spp=1, seconds=1.0, name="a", tiles=4)
    b = lterror.analyze(runs_b, reference=truth, spp=1, seconds=1.0, name="b", tiles=4)
    f = checks.blotchiest_tile("e", "s", a, b)
    assert f.measured > 5 and "tile (row 3, column 3)" in f.note


def test_ladder_rates_of_unbiased_monte_carlo():
    from lterror.example_ladder import ladder_descriptors

    rows = checks.ladder_rates("e", "s", ladder_descriptors(multiples=(1, 4, 16), n=16,
                                                            rates={"low": 1.0, "mid": 1.0, "high": 1.0}))
    bands = [r for r in rows if "squared bias" not in r.finding]
    assert {r.verdict for r in rows} == {MEASURED} and len(bands) == 3
    for r in bands:  # the synthetic ladder's error falls as 1/T in every band (95 % intervals: a
        assert r.interval[0] < 1.0 < r.interval[1], r  # seed that misses is a 1-in-7 event; this one holds)
    slow = checks.ladder_rates("e", "s", ladder_descriptors(multiples=(1, 4, 16), n=16))  # low band: T^-0.4
    assert slow[0].interval[1] < 0.7 < 1.0 and "slower than 1/T" in slow[0].note
