"""Numbers that keep their precision (issue 12, item 5): float64 in, float64 out, and a combined-MSE
variance part that survives a bias a million times its noise. The replica is a plain two-pass float64
computation of METHOD.md sections 3 and 4 written out here."""

from __future__ import annotations

import numpy as np
import pytest

import lterror
from lterror.ensemble import LUMINANCE_WEIGHTS
from lterror.io.images import read_image


def _replica(runs: np.ndarray, ref: np.ndarray, spp: np.ndarray, seconds: np.ndarray) -> dict:
    """Two-pass float64: E_n = (Y_n - Y_ref) sqrt(tau spp_n); m_n; V_hat = sum (Y_n - Ybar)^2 / (N (N-1) s^2)."""
    y = runs @ LUMINANCE_WEIGHTS
    y_ref = ref @ LUMINANCE_WEIGHTS
    tau = np.mean(seconds / spp)
    e = (y - y_ref) * np.sqrt(tau * spp)[:, None, None]
    m = (e ** 2).mean(axis=(1, 2))
    n = len(runs)
    ybar = y.mean(axis=0)
    v_hat = ((y - ybar) ** 2).sum(axis=0).mean() / (n * (n - 1))
    return {"mse": m.mean(), "mse_per_run": m, "variance_combined": v_hat,
            "bias2": ((ybar - y_ref) ** 2).mean() - v_hat}


def _bright(rng, n=6, size=16, level=1e3, noise=1e-3):
    """Bright, low-noise runs in float64: float32 would keep only ~4 of the noise's digits."""
    ref = level * (1.0 + 0.1 * rng.random((size, size, 3)))
    runs = ref + noise * rng.standard_normal((n, size, size, 3))
    return runs, ref


def test_float64_runs_and_reference_stay_float64():
    rng = np.random.default_rng(1)
    runs, ref = _bright(rng)
    spp, seconds = np.array([4.0, 4, 8, 8, 4, 4]), np.array([1.0, 1.1, 2.0, 2.2, 0.9, 1.0])
    d = lterror.analyze(list(runs), reference=ref, spp=spp, seconds=seconds, region="full")
    want = _replica(runs, ref, spp, seconds)
    # the float64 limit here: one ulp of Y (1.1e-13 at 1e3) is 1e-10 of the noise, and numpy's own
    # luminance of one run differs by that ulp in 1/8 of the pixels between `run @ w` and
    # `runs @ w` (BLAS kernels by shape); float32 anywhere would be off by 1e-4
    assert d.mse == pytest.approx(want["mse"], rel=1e-10)
    np.testing.assert_allclose(d.mse_per_run, want["mse_per_run"], rtol=1e-10)
    assert d.variance_combined == pytest.approx(want["variance_combined"], rel=1e-12)
    # bias2 is a difference of two nearly equal terms (here 1e-10 of 1e-7): compared on their scale
    assert d.bias2 == pytest.approx(want["bias2"], abs=1e-9 * want["variance_combined"])
    assert d.mean_image.dtype == np.float64
    np.testing.assert_allclose(d.mean_image, runs.mean(axis=0), rtol=1e-15)


def test_float64_npy_files_stay_float64(tmp_path):
    rng = np.random.default_rng(2)
    runs, ref = _bright(rng, n=4)
    for i, r in enumerate(runs):
        np.save(tmp_path / f"r{i}_sampleBudget_4_timeBudget_1.npy", r)
    np.save(tmp_path.parent / "ref.npy", ref)
    assert read_image(tmp_path / "r0_sampleBudget_4_timeBudget_1.npy").dtype == np.float64
    d = lterror.analyze(tmp_path, reference=tmp_path.parent / "ref.npy", region="full")
    want = _replica(runs, ref, np.full(4, 4.0), np.ones(4))
    assert d.mse == pytest.approx(want["mse"], rel=1e-12)


@pytest.mark.parametrize("offset", [1e5, 1e6])
def test_variance_part_survives_a_bias_a_million_times_the_noise(offset):
    """Runs whose mean sits offset x sigma away from the reference: the one-pass sum of squares
    lost 8e-8 (1e5) to 7e-6 (1e6) of the variance part; shifted sums keep it at rounding level."""
    rng = np.random.default_rng(3)
    n, size, sigma = 8, 16, 1.0
    ref = np.full((size, size, 1), 2.0)
    runs = ref + offset * sigma + sigma * rng.standard_normal((n, size, size, 1))
    d = lterror.analyze(list(runs), reference=ref, spp=1, seconds=1, region="full", workers=2)
    y, y_ref = runs[..., 0], ref[..., 0]
    ybar = y.mean(axis=0)
    v_hat = ((y - ybar) ** 2).sum(axis=0).mean() / (n * (n - 1))
    assert d.variance_combined == pytest.approx(v_hat, rel=1e-12)
    assert d.bias2 + d.variance_combined == pytest.approx(((ybar - y_ref) ** 2).mean(), rel=1e-12)
