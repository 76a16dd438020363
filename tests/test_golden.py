"""The golden cases: outputs of the paper authors' own implementation (../shared/golden)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import lterror
from lterror.ensemble import luminance
from lterror.io import read_image
from lterror.spectrum import radial_operator

CASES = ["ensemble64", "mixed48", "nonsquare"]
MODES = ["refless_absolute", "refless_relative", "reference_absolute", "reference_relative"]
RTOL = 1e-9


def _close(actual, expected, key):
    actual = np.asarray(actual, dtype=np.float64)
    expected = np.asarray(expected, dtype=np.float64)
    assert actual.shape == expected.shape, key
    assert np.array_equal(np.isnan(actual), np.isnan(expected)), key
    a, e = actual[~np.isnan(expected)], expected[~np.isnan(expected)]
    # relative per element; elements near zero (covariance changes sign) relative to the array's scale
    scale = np.max(np.abs(e)) if e.size else 0.0
    err = np.abs(a - e) / np.maximum(np.abs(e), 1e-6 * scale)
    assert err.max(initial=0.0) <= RTOL, f"{key}: max relative error {err.max():.3g}"


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("case", CASES)
def test_golden_case_matches_authors(golden_dir, case, mode):
    base = golden_dir / case
    reference = base / "reference.exr" if mode.startswith("reference") else None
    d = lterror.analyze(base / "renders", reference=reference, relative=mode.endswith("relative"))
    expected = np.load(base / "expected" / f"{mode}.npz")
    assert set(expected.files) <= {"n", "mse", "mse_variance", "rmse", "rmse_std", "time_per_sample",
                                   "mean_spp", "ese_mean", "ese_bands", "sdpp", "covariance"}
    for key in expected.files:
        _close(getattr(d, key), expected[key], key)


def test_golden_single_thread_equals_two_threads(golden_dir):
    """Partial states merged from two threads give the single-thread numbers (float rounding only)."""
    # the covariance image changes sign, so compare it at the scale of the array
    runs = golden_dir / "mixed48" / "renders"
    one = lterror.analyze(runs, workers=1)
    two = lterror.analyze(runs, workers=2)
    for key in ("mse", "ese_mean", "ese_bands", "sdpp", "covariance", "mse_per_run", "mean_image"):
        _close(getattr(two, key), getattr(one, key), key)


def test_golden_covariance_mean_is_mse_variance(golden_dir):
    d = lterror.analyze(golden_dir / "ensemble64" / "renders")
    assert d.covariance.mean() == pytest.approx(d.mse_variance, rel=1e-12)
    assert d.sdpp.__pow__(2).mean() == pytest.approx(d.mse, rel=1e-12)


def test_golden_parseval(golden_dir):
    """Parseval on the golden runs: the mean over all frequencies of run n's unnormalised error power
    spectrum ``P_n = |FFT2(E_n)|**2`` is ``s**2 m_n``, with ``m_n`` the descriptor's per-run MSE
    (whose mean is the authors' mse); the DC bin of the radial average is ``P_n(0, 0)``, so
    ``ese_mean[0]`` is the mean of ``P_n(0, 0)``. ``E_n`` is computed here from the run files."""
    base = golden_dir / "ensemble64"
    d = lterror.analyze(base / "renders", reference=base / "reference.exr")
    expected = np.load(base / "expected" / "reference_absolute.npz")
    s = d.region["height"]
    assert d.region["width"] == s == 64
    assert d.frequency[0] == 0 and d.frequency[1] == pytest.approx(1 / s)
    assert len(d.frequency) == s // 2 and d.ese_bands.shape == (6, s // 2)
    rows = slice(d.region["top"], d.region["top"] + s)
    cols = slice(d.region["left"], d.region["left"] + s)
    y_ref = luminance(read_image(base / "reference.exr"))[rows, cols]
    op = radial_operator(s)
    # the half spectrum's columns 1 .. s/2 - 1 stand for themselves and their mirror image
    weight = np.full(s // 2 + 1, 2.0)
    weight[[0, -1]] = 1.0
    mean_power, dc = [], []
    for run in d.runs:
        e = (luminance(read_image(Path(run["path"])))[rows, cols] - y_ref) * np.sqrt(d.time_per_sample * run["spp"])
        half = op.power_spectrum(e).reshape(s, s // 2 + 1)
        full = np.abs(np.fft.fft2(e)) ** 2
        assert (half * weight).sum() == pytest.approx(full.sum(), rel=1e-12)
        mean_power.append(full.mean())
        dc.append(half[0, 0])
    assert len(mean_power) == d.n
    np.testing.assert_allclose(mean_power, s ** 2 * np.asarray(d.mse_per_run), rtol=1e-9)
    assert np.mean(mean_power) / s ** 2 == pytest.approx(float(expected["mse"]), rel=RTOL)
    assert d.ese_mean[0] == pytest.approx(np.mean(dc), rel=1e-9)
