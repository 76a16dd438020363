"""The precomputed spectrum operators against direct per-image sampling."""

from __future__ import annotations

import numpy as np
import pytest

from lterror import spectrum
from lterror.spectrum import annular_operator, radial_operator


def _direct_radial(power_shifted: np.ndarray) -> np.ndarray:
    """METHOD.md 3.10 written out: bilinear samples on 4s angles per radius, periodic wrap."""
    s = power_shifted.shape[0]
    phi = 2 * np.pi * np.arange(4 * s) / (4 * s)
    out = np.empty(s // 2)
    for r in range(s // 2):
        x, y = s / 2 + r * np.cos(phi), s / 2 + r * np.sin(phi)
        x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
        fx, fy = x - x0, y - y0
        p = power_shifted
        v = ((1 - fx) * (1 - fy) * p[y0 % s, x0 % s] + fx * (1 - fy) * p[y0 % s, (x0 + 1) % s]
             + (1 - fx) * fy * p[(y0 + 1) % s, x0 % s] + fx * fy * p[(y0 + 1) % s, (x0 + 1) % s])
        out[r] = v.mean()
    return out


@pytest.mark.parametrize("size", [2, 8, 64])
def test_radial_operator_equals_direct_sampling(size):
    e = np.random.default_rng(size).standard_normal((size, size))
    shifted = np.abs(np.fft.fftshift(np.fft.fft2(e))) ** 2
    np.testing.assert_allclose(radial_operator(size).radial_average(e), _direct_radial(shifted), rtol=1e-12)


def test_operator_from_disk_cache_equals_fresh_build(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    radial_operator.cache_clear()
    fresh = radial_operator(32)
    assert (tmp_path / "lterror" / "radial-32-v1.npz").is_file()
    radial_operator.cache_clear()
    cached = radial_operator(32)
    assert (fresh.matrix != cached.matrix).nnz == 0
    (tmp_path / "lterror" / "radial-32-v1.npz").write_bytes(b"garbage")  # a corrupt cache is rebuilt
    radial_operator.cache_clear()
    assert (radial_operator(32).matrix != fresh.matrix).nnz == 0
    radial_operator.cache_clear()


@pytest.mark.parametrize("h, w", [(12, 20), (9, 15), (16, 16)])
def test_power_spectrum_parseval(h, w):
    """``power_spectrum`` is the half spectrum ``|rfft2(e)|**2``: every entry equals the full
    spectrum's at the same frequency, and (Parseval) the full spectrum it stands for, with the
    mirrored columns counted twice, has mean ``h w mean(e**2)``."""
    e = np.random.default_rng(h * w).standard_normal((h, w))
    op = annular_operator(h, w)
    half = op.power_spectrum(e).reshape(h, w // 2 + 1)
    full = np.abs(np.fft.fft2(e)) ** 2
    np.testing.assert_allclose(half, full[:, : w // 2 + 1], rtol=1e-12, atol=1e-12 * full.max())
    # columns 1 .. ceil(w/2) - 1 stand for themselves and their mirror image; column 0 and (even w)
    # column w/2 are their own mirrors
    weight = np.full(w // 2 + 1, 2.0)
    weight[0] = 1.0
    if w % 2 == 0:
        weight[-1] = 1.0
    assert (half * weight).sum() / (h * w) == pytest.approx(h * w * np.mean(e ** 2), rel=1e-12)
    # the operator's rows average over bins: weights of each bin sum to one
    assert op.matrix.sum() == pytest.approx(op.bins)
    np.testing.assert_allclose(op.power_spectrum(e, workers=2), op.power_spectrum(e), rtol=0, atol=0)


def test_annular_operator_bins_are_grid_averages():
    h, w = 10, 14
    e = np.random.default_rng(2).standard_normal((h, w))
    full = np.abs(np.fft.fft2(e)) ** 2
    rho = np.hypot(*np.meshgrid(np.fft.fftfreq(h), np.fft.fftfreq(w), indexing="ij"))
    b = np.rint(rho * min(h, w)).astype(int)
    expect = [full[b == k].mean() for k in range(min(h, w) // 2)]
    np.testing.assert_allclose(annular_operator(h, w).radial_average(e), expect, rtol=1e-12)
    np.testing.assert_allclose(annular_operator(h, w).frequency, np.arange(5) / 10)


def test_invalid_sizes():
    with pytest.raises(ValueError):
        spectrum.radial_operator(7)
    with pytest.raises(ValueError):
        spectrum.annular_operator(1, 9)
