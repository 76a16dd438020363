"""The statistics a descriptor carries beside METHOD.md's names (issue 12): bias2 with its
interval, the tail diagnosis, the reference-less correction and the ESE mean's band; and the
refusal to compare descriptors that are not comparable."""

from __future__ import annotations

import numpy as np
import pytest

import lterror
from lterror.errors import InputError
from lterror.example import ExampleModel
from lterror.report import compare

MODEL = ExampleModel(width=16, height=16)


def _runs(n, seed=1, offset=0.0):
    return [MODEL.sample(seed * 1000 + i, 4) + offset for i in range(n)], [MODEL.run_seconds(seed * 1000 + i, 4)
                                                                          for i in range(n)]


def test_bias2_interval_is_the_same_from_one_or_two_threads_and_sees_an_offset():
    runs, secs = _runs(30)
    one = lterror.analyze(runs, reference=MODEL.mean_image(), spp=4, seconds=secs, workers=1)
    two = lterror.analyze(runs, reference=MODEL.mean_image(), spp=4, seconds=secs, workers=2)
    np.testing.assert_allclose(one.bias2_ci95, two.bias2_ci95, rtol=1e-9, atol=1e-15)
    lo, hi = one.bias2_ci95
    assert lo < one.bias2 < hi and lo < 0 < hi and one.bias_significant is False
    biased = lterror.analyze([r + 0.05 for r in runs], reference=MODEL.mean_image(), spp=4, seconds=secs)
    assert biased.bias_significant is True and biased.bias2_ci95[0] > 0
    assert lterror.analyze(runs, spp=4, seconds=secs).bias2_ci95 is None  # no reference, no bias


def test_new_fields_round_trip(tmp_path):
    runs, secs = _runs(12)
    d = lterror.analyze(runs, reference=MODEL.mean_image(), spp=4, seconds=secs, name="pt")
    back = lterror.load(d.save(tmp_path))
    for key in ("interval_method", "refless_factor", "mse_corrected", "mse_corrected_ci95", "tail_index",
                "tail_index_se", "tail_k", "heavy_tail", "bias2_ci95", "bias_significant", "drop_nonfinite_runs"):
        assert getattr(back, key) == pytest.approx(getattr(d, key)) if isinstance(getattr(d, key), float) \
            else getattr(back, key) == getattr(d, key), key
    np.testing.assert_array_equal(back.ese_mean_ci95, d.ese_mean_ci95)
    lo, hi = d.ese_mean_ci95
    assert lo.shape == d.ese_mean.shape and np.all(lo <= d.ese_mean) and np.all(d.ese_mean <= hi)


def _pair(**changes):
    runs, secs = _runs(8, seed=2)
    base = dict(spp=4, seconds=secs)
    a = lterror.analyze(runs, name="a", **base)
    b = lterror.analyze(runs[::-1][:7] + [MODEL.sample(99, 4)], name="b", **{**base, **changes})
    return a, b


@pytest.mark.parametrize("changes, words", [
    (dict(relative=True), "error relative"),
    (dict(reference=MODEL.mean_image()), "a reference image"),
    (dict(region="full"), "region full"),
])
def test_descriptors_that_differ_are_not_compared(changes, words):
    a, b = _pair(**changes)
    with pytest.raises(InputError, match=f"'a' .*'b' .*{words}.*cannot be compared"):
        compare([a, b])


def test_channels_are_not_compared():
    a, _ = _pair()
    runs, secs = _runs(8, seed=3)
    rgb = lterror.analyze(runs, name="b", spp=4, seconds=secs, channels="rgb")
    with pytest.raises(InputError, match="channel Y.*channel R"):
        compare([a, rgb.channels["R"]])


def _lterror_reference(folder, runs):
    """A reference as `lterror generate` writes one: the mean of M runs, the variance of that mean
    per pixel and channel and of its luminance, and the JSON record naming them."""
    import json

    from lterror.ensemble import luminance
    from lterror.io.images import write_exr

    stack = np.stack(runs).astype(np.float64)
    m = len(runs)
    folder.mkdir(parents=True, exist_ok=True)
    write_exr(folder / "box.exr", stack.mean(axis=0).astype(np.float32))
    np.save(folder / "box.variance.npy", stack.var(axis=0, ddof=1) / m)
    np.save(folder / "box.variance-Y.npy", np.stack([luminance(r) for r in stack]).var(axis=0, ddof=1) / m)
    (folder / "box.json").write_text(json.dumps({
        "format": "lterror-reference", "format_version": 1, "scene": "box", "algorithm": "pt", "spp": 4, "runs": m,
        "mean": "box.exr", "variance": "box.variance.npy", "variance_luminance": "box.variance-Y.npy"}))
    return folder / "box.exr"


def test_the_noise_of_an_lterror_reference_is_subtracted(tmp_path):
    """A reference of only M = 4 runs at the runs' own budget: its noise is a quarter of the mse.
    The realised noise differs from its expectation by about sqrt(2 / 256) = 9 % (16x16 pixels):
    the corrected mse is within 30 % of the share from the mse against the true mean, while the
    uncorrected one is a whole share away."""
    ref = _lterror_reference(tmp_path / "references", [MODEL.sample(900 + i, 4) for i in range(4)])
    runs, secs = _runs(200, seed=7)
    with pytest.warns(lterror.LterrorWarning, match="reference's own noise is .* of the mse") as record:
        noisy = lterror.analyze(runs, reference=ref, spp=4, seconds=secs)
    # given on the caller's thread, from lterror's analysis (not from the statistics' thread pool)
    assert all("concurrent" not in w.filename for w in record), [w.filename for w in record]
    true = lterror.analyze(runs, reference=MODEL.mean_image(), spp=4, seconds=secs)
    share = noisy.reference_noise_mse
    assert noisy.reference_noise_known is True and share == pytest.approx(0.25 * true.mse, rel=0.3)
    assert noisy.mse_corrected == pytest.approx(noisy.mse - share)
    assert abs(noisy.mse_corrected - true.mse) < 0.3 * share < abs(noisy.mse - true.mse)
    assert noisy.bias2_corrected == pytest.approx(noisy.bias2 - noisy.reference_noise_bias2)
    assert true.reference_noise_known is False  # an array: its noise is unknown
    write = lterror.io.images.write_exr
    write(tmp_path / "mine.exr", MODEL.mean_image().astype(np.float32))
    own = lterror.analyze(runs[:20], reference=tmp_path / "mine.exr", spp=4, seconds=secs[:20])
    assert own.reference_noise_known is False and own.reference_noise_mse is None


def test_ese_runs_are_the_curves_the_mean_and_bands_average(tmp_path):
    """ese_runs holds each run's time-normalised a_n in input order: their mean is ese_mean, the
    means over the rank groups of m_n are ese_bands (METHOD.md 3.11), and it round-trips."""
    from lterror.ensemble import band_groups

    runs, secs = _runs(23)
    d = lterror.analyze(runs, reference=MODEL.mean_image(), spp=4, seconds=secs, name="pt")
    assert d.ese_runs.shape == (23, d.frequency.size)
    np.testing.assert_allclose(d.ese_runs.mean(axis=0), d.ese_mean, rtol=1e-12)
    ranks = np.argsort(d.mse_per_run, kind="stable")
    for g, (lo, hi) in enumerate(band_groups(23)):
        np.testing.assert_allclose(d.ese_runs[ranks[lo:hi]].mean(axis=0), d.ese_bands[g], rtol=1e-12)
    # Parseval: a_n's level tracks s^2 m_n, so the worst run by m_n has more power than the best
    worst, best = int(np.argmax(d.mse_per_run)), int(np.argmin(d.mse_per_run))
    assert d.ese_runs[worst].sum() > d.ese_runs[best].sum()
    np.testing.assert_array_equal(lterror.load(d.save(tmp_path)).ese_runs, d.ese_runs)
