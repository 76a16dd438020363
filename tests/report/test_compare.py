"""The equal-time verdict, over many seeded pairs of ensembles from the example model."""

from __future__ import annotations

import numpy as np
import pytest

from lterror.ensemble import luminance
from lterror.example import ExampleModel
from lterror.report import compare, ratio_interval, verdict

N = 100        # runs per ensemble
PAIRS = 200    # seeded pairs per condition
SPP = 4
# 16x16 white noise plus fireflies (1 per run on average) keeps a pair at ~25 ms and makes m_n
# right-skewed like an MLT ensemble's: coefficient of variation 0.60, skewness 1.0 (measured on
# 6000 runs)
MODEL = ExampleModel(width=16, height=16, white=0.5, lowfreq=0.0, outlier_rate=1.0, outlier_amplitude=3.0)
# the same images rendered 1/0.7 times faster: the true per-second mse ratio is exactly 0.7
FASTER = ExampleModel(width=16, height=16, white=0.5, lowfreq=0.0, outlier_rate=1.0, outlier_amplitude=3.0,
                      seconds_per_sample=MODEL.seconds_per_sample * 0.7)


def _raw_mse(seed0: int) -> np.ndarray:
    ref = luminance(MODEL.mean_image())
    return np.array([np.mean((luminance(MODEL.sample(seed0 + i, SPP)) - ref) ** 2) for i in range(N)])


def _per_second(model: ExampleModel, raw: np.ndarray, seed0: int) -> np.ndarray:
    """m_n of METHOD.md 3.4-3.5: E_n = (Y_n - Y_ref) sqrt(tau spp), tau = mean t_n / spp."""
    tau = np.mean([model.run_seconds(seed0 + i, SPP) / SPP for i in range(N)])
    return raw * tau * SPP


@pytest.mark.slow
def test_verdict_over_seeded_pairs():
    # the faster model renders the same images per seed: only its times differ
    np.testing.assert_array_equal(MODEL.sample(5, SPP), FASTER.sample(5, SPP))
    same_says_none = found = 0
    for p in range(PAIRS):
        sa, sb = 1_000_000 + 1000 * p, 2_000_000 + 1000 * p
        raw_a, raw_b = _raw_mse(sa), _raw_mse(sb)
        a = _per_second(MODEL, raw_a, sa)
        b = _per_second(MODEL, raw_b, sb)
        b_fast = _per_second(FASTER, raw_b, sb)
        # same model: the lower of the two is "best", compared with the other
        lo_m, hi_m = (a, b) if a.mean() <= b.mean() else (b, a)
        sig, text = verdict("A", "B", *ratio_interval(lo_m, hi_m, resamples=2000, seed=p))
        same_says_none += text.startswith("no significant difference") and not sig
        # true ratio 0.7
        sig, text = verdict("fast", "slow", *ratio_interval(b_fast, a, resamples=2000, seed=p))
        found += sig and text.startswith("fast has lower error than slow: ratio ")
    # Measured with these seeds: 190/200 and 197/200; over random pools the interval covers
    # 0.94-0.96 of the time and the power is ~0.97 at N = 100.
    # False failure: P(Binomial(200, 0.06) > 20) ~ 0.6 %; P(Binomial(200, 0.03) > 20) < 1e-6.
    assert same_says_none / PAIRS >= 0.90, f"same model: 'no significant difference' in {same_says_none}/{PAIRS}"
    assert found / PAIRS >= 0.90, f"true ratio 0.7: difference found in {found}/{PAIRS}"


def test_verdict_text_format():
    sig, text = verdict("A", "B", 0.61, 0.52, 0.72)
    assert sig and text == "A has lower error than B: ratio 0.61, 95 % interval 0.52-0.72"
    sig, text = verdict("A", "B", 0.9, 0.7, 1.1)
    assert not sig and text.startswith("no significant difference")


def test_ratio_interval_brackets_the_ratio():
    rng = np.random.default_rng(1)
    a, b = rng.gamma(2.0, 1.0, 64), rng.gamma(2.0, 2.0, 64)
    r, lo, hi = ratio_interval(a, b)
    assert lo < r < hi and r == pytest.approx(a.mean() / b.mean())


def test_compare_ranks_real_descriptors(report_data):
    rows = compare([report_data["mlt"], report_data["pt"]])
    best = [r for r in rows if r.is_best]
    assert len(best) == 1 and best[0].name == "pt" and best[0].ratio == 1.0
    other = next(r for r in rows if not r.is_best)
    assert other.ratio == pytest.approx(report_data["mlt"].mse / report_data["pt"].mse)
    assert other.ratio_ci95[0] <= other.ratio <= other.ratio_ci95[1]
    assert other.mse_ci95 == tuple(report_data["mlt"].mse_ci95)


def test_mean_images_that_disagree_are_flagged(report_data, tmp_path):
    """A biased algorithm (the same model's runs, twice as bright) is flagged; unbiased ones are not."""
    import lterror
    from lterror.io.images import read_image
    from lterror.io.runsets import Run
    from lterror.report import agreement_notes, mean_disagreement

    pt = report_data["pt"]
    biased = lterror.analyze([Run(tmp_path / f"b{i}.exr", r["spp"], r["seconds"], r["seed"],
                                  array=read_image(r["path"]) * 2.0) for i, r in enumerate(pt.runs[:12])],
                             name="biased")
    unbiased = lterror.analyze([Run(tmp_path / f"u{i}.exr", r["spp"], r["seconds"], r["seed"],
                                    array=read_image(r["path"])) for i, r in enumerate(pt.runs[12:])],
                               name="unbiased")
    # same true mean: ~5 % by chance; over 30 seeded null pairs the largest share was 0.12
    assert mean_disagreement(pt, report_data["mlt"]) < 0.15
    assert mean_disagreement(unbiased, biased) > 0.5
    notes = agreement_notes([unbiased, biased])
    assert len(notes) == 1 and "do not converge to the same image" in notes[0]
    assert agreement_notes([pt, report_data["mlt"]]) == []


def test_intervals_of_more_than_two_algorithms_hold_together(report_data):
    """K = 3: the intervals are simultaneous over the three pairs (max-t), wider than the pair's."""
    import copy

    pt, mlt = report_data["pt"], report_data["mlt"]
    # a third algorithm whose every run has twice mlt's error (not the same runs, which compare
    # refuses: the intervals assume independent ensembles)
    twin = copy.deepcopy(mlt)
    for key in ("mse", "mse_corrected"):
        object.__setattr__(twin, key, 2.0 * getattr(mlt, key))
    object.__setattr__(twin, "mse_per_run", 2.0 * np.asarray(mlt.mse_per_run))
    object.__setattr__(twin, "name", "mlt twice")
    pair = {r.name: r for r in compare([pt, mlt])}
    three = {r.name: r for r in compare([pt, mlt, twin])}
    assert pair[mlt.name].ratio_confidence == three[mlt.name].ratio_confidence == 0.95
    (lo2, hi2), (lo3, hi3) = pair[mlt.name].ratio_ci95, three[mlt.name].ratio_ci95
    assert lo3 < lo2 < pair[mlt.name].ratio < hi2 < hi3
    assert three[mlt.name].ratio == pytest.approx(pair[mlt.name].ratio)
    # the ratio is scale-free: twice the errors, twice the interval; the best is lowest only if below both
    assert three["mlt twice"].ratio_ci95 == pytest.approx(2.0 * np.asarray(three[mlt.name].ratio_ci95), rel=1e-9)
    best = three[pt.name]
    assert best.is_best and (best.verdict.startswith("lowest error: significantly below every other")
                             == (three[mlt.name].significant and three["mlt twice"].significant))


def test_ensembles_that_share_runs_are_refused(report_data, tmp_path):
    """One ensemble under two names, or two that share runs, would be compared as if independent."""
    import copy

    import lterror
    from lterror.errors import InputError
    from lterror.io.images import read_image
    from lterror.io.runsets import Run
    from lterror.maps import winner_map

    pt = report_data["pt"]
    again = copy.deepcopy(pt)
    object.__setattr__(again, "name", "pt again")
    with pytest.raises(InputError, match=r"'pt' \(24 runs\) and 'pt again' \(24 runs\) share 24 runs: their "
                                         r"comparison assumes independent ensembles"):
        compare([report_data["mlt"], pt, again])
    with pytest.raises(InputError, match="share 24 runs"):
        winner_map(pt, again)
    # with a reference a run's error does not depend on the others: runs 0-15 and 8-23 share 8
    reference = pt.reference

    def part(name, rows):
        return lterror.analyze([Run(tmp_path / f"{name}{i}.exr", r["spp"], r["seconds"], r["seed"],
                                    array=read_image(r["path"])) for i, r in enumerate(rows)],
                               reference=reference, name=name)

    first, last = part("first", pt.runs[:16]), part("last", pt.runs[8:])
    with pytest.raises(InputError, match=r"'first' \(16 runs\) and 'last' \(16 runs\) share 8 runs"):
        compare([first, last])
    disjoint = part("rest", pt.runs[16:])
    assert len(compare([first, disjoint])) == 2


def test_a_best_that_is_not_below_every_other_is_tied():
    from lterror.descriptor import Descriptor

    rng = np.random.default_rng(3)

    def desc(name, scale):
        m = rng.lognormal(0.0, 0.5, 48) * scale
        return Descriptor(name=name, n=48, mse=float(m.mean()), mse_variance=float(m.var(ddof=1)), rmse=1.0,
                          rmse_std=0.1, time_per_sample=1.0, mean_spp=1.0, expected_mse_combined=1.0,
                          bias2=None, mse_ci95=(0.0, 1.0), frequency=np.zeros(1), ese_mean=np.zeros(1),
                          ese_bands=np.zeros((6, 1)), sdpp=np.zeros((2, 2)), covariance=np.zeros((2, 2)),
                          mse_per_run=m, mean_image=np.zeros((2, 2, 1)))

    rows = {r.name: r for r in compare([desc("a", 1.0), desc("b", 1.02), desc("c", 3.0)])}
    best = next(r for r in rows.values() if r.is_best)
    other = "b" if best.name == "a" else "a"
    assert best.name in ("a", "b") and "tied for the lowest error" in best.verdict and other in best.verdict
    assert rows["c"].significant and not rows[other].significant


def test_the_order_of_the_algorithms_does_not_change_the_intervals(report_data):
    pt, mlt = report_data["pt"], report_data["mlt"]
    a = {r.name: r for r in compare([pt, mlt])}
    b = {r.name: r for r in compare([mlt, pt])}
    assert a[mlt.name].ratio_ci95 == b[mlt.name].ratio_ci95 and a[mlt.name].verdict == b[mlt.name].verdict
