"""Winner maps, bias maps, the 2D spectrum's anisotropy and local ESE on synthetic sums (issue 15).

The error rates over many seeded trials are measured in benchmarks/maps.py; here a few seeds each,
with the false-failure probability of every statistical assertion stated beside it.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.fft
import scipy.ndimage

from lterror.errors import InputError
from lterror.maps import (
    anisotropy,
    benjamini_hochberg,
    bias_from_moments,
    local_from_tiles,
    winner_from_moments,
)
from lterror.spectrum import TileSpectra, full_plane

BUDGET_SECONDS = 20


def _moments(rng, variance, n):
    e = rng.standard_normal((n, *variance.shape)) * np.sqrt(variance)
    x = e * e
    return x.mean(axis=0), (x * x).mean(axis=0)


def _halves(rng, n=100, h=32, w=32, *, null=False):
    """A has half B's variance in the left half and double in the right (or the same everywhere)."""
    va, vb = np.ones((h, w)), np.ones((h, w))
    if not null:
        va[:, : w // 2], va[:, w // 2:] = 0.5, 2.0
    return _moments(rng, va, n), _moments(rng, vb, n)


def test_benjamini_hochberg_matches_the_step_up_rule():
    p = np.array([0.001, 0.008, 0.039, 0.041, 0.042, 0.06, 0.074, 0.205, 0.212, 0.216])
    q = benjamini_hochberg(p)
    # BH at 5 %: the largest i with p_(i) <= 0.05 i / 10 is i = 2, so exactly two discoveries
    assert np.flatnonzero(q <= 0.05).tolist() == [0, 1]
    assert q[0] == pytest.approx(0.01) and q[1] == pytest.approx(0.04)
    assert np.all(np.diff(q) >= 0) and q.max() <= 1


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_winner_map_finds_each_half(seed):
    rng = np.random.default_rng(seed)
    (m2a, m4a), (m2b, m4b) = _halves(rng)
    r = winner_from_moments(100, m2a, m4a, 100, m2b, m4b, fdr=0.05)
    left, right = r.winner[:, :16], r.winner[:, 16:]
    # measured power 0.915 per pixel (benchmarks/maps.py); a half of 512 pixels below 0.7 has
    # probability < 1e-30 even with correlated BH thresholds
    assert np.mean(left == 1) >= 0.7 and np.mean(right == -1) >= 0.7
    # false discoveries are wrong-direction ones; their proportion
    disc = r.winner != 0
    wrong = np.sum(left == -1) + np.sum(right == 1)
    assert wrong / max(disc.sum(), 1) <= 0.05
    assert r.share_a == pytest.approx(np.mean(r.winner == 1)) and r.share_a + r.share_b <= 1
    assert np.all(r.log_ratio[:, :16] < 0.4) and np.median(r.log_ratio[:, 16:]) == pytest.approx(np.log(2), abs=0.1)


def test_winner_map_under_the_global_null():
    # 20 trials of A = B: BH keeps the chance of any discovery at most 5 % (measured 3-5 %); 6 or
    # more of 20 has probability 3e-4 at 5 %
    hits = 0
    for seed in range(20):
        rng = np.random.default_rng(100 + seed)
        (m2a, m4a), (m2b, m4b) = _halves(rng, h=16, w=16, null=True)
        hits += bool(np.any(winner_from_moments(100, m2a, m4a, 100, m2b, m4b).winner))
    assert hits <= 5


def test_one_firefly_is_not_a_discovery():
    rng = np.random.default_rng(7)
    n = 100
    e = rng.standard_normal((2, n, 8, 8))
    e[0, 3, 4, 4] = 1e3  # one run of A with a huge error at one pixel
    x = e * e
    r = winner_from_moments(n, x[0].mean(0), (x[0] ** 2).mean(0), n, x[1].mean(0), (x[1] ** 2).mean(0))
    assert r.log_ratio[4, 4] > 5 and abs(r.statistic[4, 4]) < 1.5 and r.winner[4, 4] == 0


def test_winner_map_refuses_bad_input():
    z = np.ones((4, 4))
    with pytest.raises(InputError, match="between 0 and 1"):
        winner_from_moments(10, z, z, 10, z, z, fdr=1.5)
    with pytest.raises(InputError, match="same --region"):
        winner_from_moments(10, z, z, 10, np.ones((2, 2)), np.ones((2, 2)))


def _bias_sums(rng, n, offset):
    d = rng.standard_normal((n, *offset.shape)) + offset
    mean = d.mean(axis=0)
    se = np.sqrt(((d - mean) ** 2).sum(axis=0) / (n * (n - 1)))
    return mean, se


def test_bias_map_finds_the_offset_square():
    rng = np.random.default_rng(11)
    offset = np.zeros((32, 32))
    offset[8:16, 20:28] = 0.5
    mean, se = _bias_sums(rng, 64, offset)
    b = bias_from_moments(64, mean, se)
    inside = b.significant[8:16, 20:28]
    # t about 4 inside (power 0.95 measured in the benchmark); below 0.7 of 64 pixels: p < 1e-6
    assert np.mean(inside == 1) >= 0.7
    outside = np.ones_like(offset, dtype=bool)
    outside[8:16, 20:28] = False
    assert np.sum(b.significant[outside] != 0) <= 3  # FDR 5 % of about 60 discoveries
    assert b.share == pytest.approx(np.mean(b.significant != 0))


def test_bias_map_under_the_global_null():
    hits = sum(bool(np.any(bias_from_moments(64, *_bias_sums(np.random.default_rng(200 + s), 64,
                                                                 np.zeros((16, 16)))).significant))
               for s in range(20))
    assert hits <= 5  # as for the winner map: P(>= 6 of 20 | 5 %) = 3e-4


def test_full_plane_is_the_shifted_full_spectrum():
    rng = np.random.default_rng(3)
    for h, w in ((16, 16), (12, 20), (9, 7)):
        e = rng.standard_normal((h, w))
        half = np.abs(scipy.fft.rfft2(e)) ** 2
        full = np.fft.fftshift(np.abs(np.fft.fft2(e)) ** 2)
        np.testing.assert_allclose(full_plane(half, h, w), full, rtol=1e-12, atol=1e-12 * full.max())


def test_anisotropy_of_error_correlated_along_x():
    rng = np.random.default_rng(5)
    s, n = 64, 8
    spectra = []
    for _ in range(n):
        white = rng.standard_normal((s, s))
        along_x = scipy.ndimage.uniform_filter1d(white, 9, axis=1, mode="wrap")  # smooth along x only
        spectra.append(np.fft.fftshift(np.abs(np.fft.fft2(along_x)) ** 2))
    bands = anisotropy(np.mean(spectra, axis=0))
    # the power sits at kx ~ 0, i.e. on the y axis of the frequency plane
    for b in bands[1:]:
        assert b["x_over_y"] < 0.05 and b["axes_over_diagonals"] > 3
    white = np.mean([np.abs(np.fft.fft2(rng.standard_normal((s, s)))) ** 2 for _ in range(n)], axis=0)
    for b in anisotropy(np.fft.fftshift(white)):
        assert 0.8 < b["axes_over_diagonals"] < 1.25 and 0.8 < b["x_over_y"] < 1.25


def test_local_ese_locates_a_correlated_tile():
    rng = np.random.default_rng(9)
    tiles = TileSpectra.of(64, 64, 4)
    total = np.zeros((4, 4, tiles.operator.bins))
    for _ in range(16):
        e = rng.standard_normal((64, 64))
        blob = scipy.ndimage.gaussian_filter(rng.standard_normal((64, 64)), 3, mode="wrap") * 12
        e[16:32, 32:48] = blob[16:32, 32:48]
        total += tiles.radial_averages(e)
    local = local_from_tiles(total / 16, tiles.frequency, tile_height=16, tile_width=16)
    k = np.unravel_index(np.argmax(local.ratio), local.ratio.shape)
    assert k == (1, 2)
    others = np.delete(local.ratio.ravel(), 1 * 4 + 2)
    assert local.ratio[1, 2] > 10 and np.all((others > 0.5) & (others < 2))


