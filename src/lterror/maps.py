"""Where in the image: winner maps, bias maps, the 2D error spectrum's anisotropy and local ESE.

The ESE and the mse average over the whole analysis region. The maps here say *where* one
algorithm beats another, where the mean of the runs is off the reference, and where the error is
blotchy, each from the per-pixel sums the analysis already accumulates (no run is read again):

- :func:`winner_map`: per pixel, a Welch test of ``E[E_n^2]`` of two algorithms from ``mean_n E_n^2``
  (``sdpp**2``) and ``mean_n E_n^4`` (``error_moment4``), with the false discovery rate controlled
  across pixels by Benjamini and Hochberg (1995).
- :func:`bias_map`: per pixel, a Student t test of ``mean_n (Y_n - Y_ref) = 0`` from ``bias_image`` and
  ``bias_se``, FDR-controlled the same way.
- :func:`anisotropy`: power of ``spectrum_2d`` along the frequency axes against the diagonals, per band.
- :func:`local_ese`: the tiles' ensemble-mean spectra (``tile_ese``) as a map of their low- to
  high-frequency power ratio.

The measured type-I error, false discovery proportion and power are in ``benchmarks/maps.py``
(docs/statistics.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lterror.errors import InputError

#: the frequency bands of :func:`anisotropy`, in cycles per pixel (the radius of the frequency)
ANISOTROPY_BANDS = ((0.0, 0.125), (0.125, 0.25), (0.25, 0.5))
#: half-width of the axis and diagonal sectors of :func:`anisotropy` (radians): 8 sectors of 45 degrees
_SECTOR = math.pi / 8
#: the boundary between low and high frequencies of a tile's spectrum (cycles per pixel)
LOCAL_SPLIT = 0.25


def benjamini_hochberg(p: np.ndarray) -> np.ndarray:
    """Benjamini-Hochberg adjusted p-values (q-values) of an array of p-values, same shape.

    ``q_(i) = min_{j >= i} p_(j) m / j`` over the p-values sorted ascending, capped at 1; rejecting
    every ``q <= alpha`` is the BH step-up procedure, whose false discovery rate is at most ``alpha``
    for independent or positively dependent tests (Benjamini and Hochberg 1995; Benjamini and
    Yekutieli 2001). NaN p-values count as 1.
    """
    p = np.asarray(p, dtype=np.float64)
    flat = np.where(np.isfinite(p), p, 1.0).ravel()
    m = flat.size
    if m == 0:
        return p.copy()
    order = np.argsort(flat, kind="stable")
    scaled = flat[order] * m / np.arange(1, m + 1)
    q_sorted = np.minimum.accumulate(scaled[::-1])[::-1]
    q = np.empty(m)
    q[order] = np.minimum(q_sorted, 1.0)
    return q.reshape(p.shape)


@dataclass(frozen=True, kw_only=True, eq=False)
class WinnerMap:
    """Per pixel of the analysis region: which of two algorithms has the lower error variance.

    Attributes
    ----------
    log_ratio : numpy.ndarray
        ``ln(V_a / V_b)``, ``V = mean_n E_n^2`` per second (NaN where both are 0): negative where A
        has the lower error.
    statistic, df, p_value, q_value : numpy.ndarray
        Welch's t of ``V_a - V_b``, its Welch-Satterthwaite degrees of freedom, the two-sided p-value
        and the Benjamini-Hochberg q-value.
    winner : numpy.ndarray
        int8: ``+1`` where A is better (``q <= fdr`` and ``V_a < V_b``), ``-1`` where B is better,
        ``0`` where there is no evidence either way.
    share_a, share_b : float
        Share of the region's pixels that A (B) wins.
    fdr : float
        The false discovery rate controlled over the region's pixels.
    names : tuple of str
        (A's name, B's name).
    mean_disagreement : float or None
        Without a reference: the share of pixels where the two mean images differ
        (:func:`lterror.report.compare.mean_disagreement`); above
        :data:`lterror.report.compare.DISAGREEMENT_SHARE` the runs do not converge to the same image and
        a variance is not the error (``means_disagree``).
    """

    log_ratio: np.ndarray
    statistic: np.ndarray
    df: np.ndarray
    p_value: np.ndarray
    q_value: np.ndarray
    winner: np.ndarray
    share_a: float
    share_b: float
    fdr: float
    names: tuple[str, str] = ("A", "B")
    mean_disagreement: float | None = None
    means_disagree: bool = False


def winner_from_moments(n_a: int, m2_a: np.ndarray, m4_a: np.ndarray, n_b: int, m2_b: np.ndarray,
                        m4_b: np.ndarray, *, fdr: float = 0.05, names: tuple[str, str] = ("A", "B")) -> WinnerMap:
    """The winner map from per-pixel moments of the squared errors ``X_n = E_n^2``.

    With ``m2 = mean_n X_n`` and ``m4 = mean_n X_n^2`` (``mean_n E_n^4``) over ``n`` runs, the sample
    variance of ``X`` is ``s^2 = n / (n - 1) (m4 - m2^2)``, and Welch's statistic is
    ``t = (m2_a - m2_b) / sqrt(s_a^2 / n_a + s_b^2 / n_b)`` with the Welch-Satterthwaite degrees of
    freedom (Welch 1947). The test is on the raw means, not on ``ln(m2)``: one firefly ``x`` in ``n``
    runs raises both the mean and its standard error by about ``x / n``, so it alone gives
    ``|t|`` near 1, not a discovery. The p-values are two-sided; the q-values those of
    :func:`benjamini_hochberg` over all pixels.
    """
    from scipy.stats import t as student_t

    if not 0 < fdr < 1:
        raise InputError(f"fdr = {fdr!r}: the false discovery rate must lie between 0 and 1 (e.g. 0.05)")
    if n_a < 2 or n_b < 2:
        raise InputError(f"winner map: {names[0]} has {n_a} and {names[1]} {n_b} runs; each needs at least 2")
    m2_a, m4_a, m2_b, m4_b = (np.asarray(x, dtype=np.float64) for x in (m2_a, m4_a, m2_b, m4_b))
    if not m2_a.shape == m4_a.shape == m2_b.shape == m4_b.shape:
        raise InputError(f"winner map: {names[0]}'s region is {m2_a.shape} pixels, {names[1]}'s {m2_b.shape}; "
                         "analyse both with the same --region")
    # s^2 / n of each: the variance of the mean of X (clipped at 0 against rounding)
    va = np.maximum(m4_a - m2_a * m2_a, 0.0) / (n_a - 1)
    vb = np.maximum(m4_b - m2_b * m2_b, 0.0) / (n_b - 1)
    se2 = va + vb
    diff = m2_a - m2_b
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(se2 > 0, diff / np.sqrt(se2), 0.0)
        df = np.where(se2 > 0, se2 * se2 / (va * va / (n_a - 1) + vb * vb / (n_b - 1)), float(n_a + n_b - 2))
        log_ratio = np.log(m2_a / m2_b)
    df = np.where(np.isfinite(df), df, float(n_a + n_b - 2))
    p = np.where(se2 > 0, 2.0 * student_t.sf(np.abs(t), df), 1.0)
    q = benjamini_hochberg(p)
    found = q <= fdr
    winner = np.zeros(p.shape, dtype=np.int8)
    winner[found & (diff < 0)] = 1
    winner[found & (diff > 0)] = -1
    return WinnerMap(log_ratio=log_ratio, statistic=t, df=df, p_value=p, q_value=q, winner=winner,
                     share_a=float(np.mean(winner == 1)), share_b=float(np.mean(winner == -1)), fdr=float(fdr),
                     names=names)


def _needs(d, key: str, what: str):
    value = getattr(d, key, None)
    if value is None:
        raise InputError(f"descriptor {d.name!r} has no {key} (written by an earlier lterror): the {what} needs "
                         "it; analyse the runs again with `lterror analyze`")
    return np.asarray(value, dtype=np.float64)


def winner_map(a, b, *, fdr: float = 0.05) -> WinnerMap:
    """Where algorithm A's time-normalised error variance is lower than B's, per pixel.

    Both descriptors hold ``sdpp`` (``sqrt(mean_n E_n^2)``) and ``error_moment4`` (``mean_n E_n^4``)
    of their region; :func:`winner_from_moments` tests each pixel and controls the false discovery
    rate over the region at ``fdr`` (Benjamini-Hochberg). Without a reference, each ``E_n^2`` is low
    by the factor ``refless_factor`` (METHOD.md section 4), which is divided out, and the mean images
    are first checked to agree (:func:`lterror.report.compare.mean_disagreement`): where they do not,
    a lower variance is not a lower error, and the result says so (``means_disagree``).

    Parameters
    ----------
    a, b : Descriptor
        Comparable descriptors (:func:`lterror.descriptor.check_comparable`) of the same scene.
    fdr : float
        False discovery rate over the region's pixels (default 5 %).

    Returns
    -------
    WinnerMap
        ``log_ratio``, ``q_value``, the three-way ``winner`` map, ``share_a`` and ``share_b``.
    """
    from lterror.descriptor import check_comparable, check_independent

    check_comparable([a, b])
    check_independent([a, b])
    fa, fb = float(a.refless_factor or 1.0), float(b.refless_factor or 1.0)
    m4a, m4b = _needs(a, "error_moment4", "winner map"), _needs(b, "error_moment4", "winner map")
    m2a, m2b = np.asarray(a.sdpp, dtype=np.float64) ** 2, np.asarray(b.sdpp, dtype=np.float64) ** 2
    result = winner_from_moments(int(a.n), m2a / fa, m4a / fa**2, int(b.n), m2b / fb, m4b / fb**2, fdr=fdr,
                                 names=(a.name, b.name))
    if str(a.reference) == "mean" or str(b.reference) == "mean":
        from dataclasses import replace

        from lterror.report.compare import DISAGREEMENT_SHARE, mean_disagreement

        share = mean_disagreement(a, b)
        result = replace(result, mean_disagreement=share,
                         means_disagree=share is not None and share > DISAGREEMENT_SHARE)
    return result


@dataclass(frozen=True, kw_only=True, eq=False)
class BiasMap:
    """Per pixel of the region: is the mean of the runs different from the reference?

    ``bias`` is ``mean_n (Y_n - Y_ref)`` (divided by ``Y_ref + 0.001`` for relative error), ``statistic``
    its Student t with ``n - 1`` degrees of freedom, ``p_value``, ``q_value`` (Benjamini-Hochberg),
    ``significant`` (int8: ``+1`` mean above the reference, ``-1`` below, ``0`` no evidence) and
    ``share`` (of the region's pixels that are significant).
    """

    bias: np.ndarray
    statistic: np.ndarray
    p_value: np.ndarray
    q_value: np.ndarray
    significant: np.ndarray
    share: float
    fdr: float
    name: str = ""


def bias_from_moments(n: int, bias: np.ndarray, se: np.ndarray, *, fdr: float = 0.05, name: str = "") -> BiasMap:
    """The bias map from the per-pixel mean difference ``bias`` and its standard error ``se``.

    ``se = sqrt(sum_n (d_n - dbar)^2 / (n (n - 1)))``; ``t = bias / se`` is Student's t with ``n - 1``
    degrees of freedom for runs of equal budget (unequal budgets make the runs' variances differ and
    the test approximate); two-sided p-values, q-values over all pixels (Benjamini-Hochberg).
    """
    from scipy.stats import t as student_t

    if not 0 < fdr < 1:
        raise InputError(f"fdr = {fdr!r}: the false discovery rate must lie between 0 and 1 (e.g. 0.05)")
    bias, se = np.asarray(bias, dtype=np.float64), np.asarray(se, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(se > 0, bias / se, np.where(bias == 0, 0.0, np.inf * np.sign(bias)))
    p = 2.0 * student_t.sf(np.abs(t), max(1, n - 1))
    q = benjamini_hochberg(p)
    sig = np.zeros(p.shape, dtype=np.int8)
    sig[(q <= fdr) & (bias > 0)] = 1
    sig[(q <= fdr) & (bias < 0)] = -1
    return BiasMap(bias=bias, statistic=t, p_value=p, q_value=q, significant=sig,
                   share=float(np.mean(sig != 0)), fdr=float(fdr), name=name)


def bias_map(d, *, fdr: float = 0.05) -> BiasMap:
    """Where the mean of a descriptor's runs differs from its reference (FDR-controlled at ``fdr``).

    It shows a biased algorithm (blur, clamping) and equally a noisy or mismatched reference, which
    otherwise inflates every algorithm's error alike. Needs a descriptor analysed against a
    reference (its ``bias_image`` and ``bias_se``).
    """
    if str(d.reference) == "mean":
        raise InputError(f"descriptor {d.name!r} was analysed without a reference: the mean of its runs is its "
                         "reference, so it has no bias map; analyse with --reference")
    return bias_from_moments(int(d.n), _needs(d, "bias_image", "bias map"), _needs(d, "bias_se", "bias map"),
                             fdr=fdr, name=d.name)


def _signed_frequencies(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Signed frequencies (cycles per pixel) of the rows and columns of an fftshifted spectrum."""
    return np.fft.fftshift(np.fft.fftfreq(height)), np.fft.fftshift(np.fft.fftfreq(width))


def anisotropy(spectrum_2d: np.ndarray, *, bands=ANISOTROPY_BANDS) -> list[dict]:
    """Directional structure of a mean 2D error power spectrum (fftshifted, DC at ``(h/2, w/2)``).

    Each entry at signed frequency ``(fy, fx)`` (cycles per pixel) lies at radius
    ``rho = sqrt(fx^2 + fy^2)`` and angle ``theta = atan2(fy, fx)``; the eight 45-degree sectors
    centred on the axes and the diagonals split each band ``lo < rho <= hi`` into the
    *x axis* (``theta`` within 22.5 degrees of 0 or 180: horizontal frequencies, error that varies
    along x), the *y axis* (within 22.5 degrees of +-90) and the *diagonals*. Per band:
    ``axes_over_diagonals`` (mean power on both axes over that on the diagonals; 1 for isotropic
    error, above 1 for scanline, tile or axis-aligned mutation artefacts) and ``x_over_y`` (x axis over
    y axis: below 1 when the error is correlated along x, smooth in that direction). DC is excluded;
    a band with no entry in a sector gives None.
    """
    s = np.asarray(spectrum_2d, dtype=np.float64)
    fy, fx = _signed_frequencies(*s.shape)
    gy, gx = np.meshgrid(fy, fx, indexing="ij")
    rho = np.hypot(gx, gy)
    # angle to the x axis folded into [0, pi/2]
    angle = np.arctan2(np.abs(gy), np.abs(gx))
    x_axis, y_axis = angle < _SECTOR, angle > math.pi / 2 - _SECTOR
    diagonal = ~x_axis & ~y_axis
    out = []
    def mean(sel):
        return float(s[sel].mean()) if sel.any() else None

    for lo, hi in bands:
        ring = (rho > lo) & (rho <= hi)
        px, py, pd = mean(ring & x_axis), mean(ring & y_axis), mean(ring & diagonal)
        axes = None if px is None or py is None else mean(ring & (x_axis | y_axis))
        out.append({"band": [lo, hi],
                    "axes_over_diagonals": None if axes is None or not pd else axes / pd,
                    "x_over_y": None if px is None or not py else px / py})
    return out


def radial_of_spectrum_2d(spectrum_2d: np.ndarray, operator) -> np.ndarray:
    """The radial (or annular) average of METHOD.md 3.10 applied to an fftshifted full spectrum:
    unshift it and take the half plane the operator acts on (:mod:`lterror.spectrum`). Applied to a
    descriptor's ``spectrum_2d`` it gives its ``ese_mean``, the mean being linear."""
    full = np.fft.ifftshift(np.asarray(spectrum_2d, dtype=np.float64))
    half = full[:, : full.shape[1] // 2 + 1]
    return operator.matrix @ np.ascontiguousarray(half).ravel()


@dataclass(frozen=True, kw_only=True, eq=False)
class LocalESE:
    """The region in ``tiles x tiles`` tiles: each tile's ensemble-mean spectrum (``spectra``,
    ``tiles x tiles x bins`` at ``frequency``), its mean power (``power``, its share of the mse) and
    ``ratio``: mean power below :data:`LOCAL_SPLIT` cycles per pixel (DC excluded) over that above.
    White error gives about 1, blotchy (correlated) error much more; ``tile_height``, ``tile_width``
    are the tiles' size in pixels (the region's rows and columns beyond ``tiles`` whole tiles are
    not in any tile)."""

    spectra: np.ndarray
    frequency: np.ndarray
    ratio: np.ndarray
    power: np.ndarray
    tile_height: int
    tile_width: int

    @property
    def tiles(self) -> int:
        return self.spectra.shape[0]


def local_from_tiles(tile_ese: np.ndarray, tile_frequency: np.ndarray, *, tile_height: int,
                     tile_width: int) -> LocalESE:
    """:class:`LocalESE` from the tiles' mean spectra (``K x K x bins``) and their frequencies."""
    spectra = np.asarray(tile_ese, dtype=np.float64)
    f = np.asarray(tile_frequency, dtype=np.float64)
    low, high = (f > 0) & (f < LOCAL_SPLIT), f >= LOCAL_SPLIT
    if not low.any() or not high.any():
        raise InputError(f"tiles of {tile_height}x{tile_width} pixels are too small for a low/high-frequency "
                         "ratio; use fewer tiles (--tiles)")
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = spectra[..., low].mean(axis=-1) / spectra[..., high].mean(axis=-1)
    power = spectra.mean(axis=-1) / (tile_height * tile_width)
    return LocalESE(spectra=spectra, frequency=f, ratio=ratio, power=power, tile_height=int(tile_height),
                    tile_width=int(tile_width))


def local_ese(d) -> LocalESE:
    """The local ESE of a descriptor analysed with tiles (``--tiles K``, its ``tile_ese``)."""
    spectra = _needs(d, "tile_ese", "local ESE")
    k = spectra.shape[0]
    h, w = np.shape(d.sdpp)
    return local_from_tiles(spectra, _needs(d, "tile_frequency", "local ESE"), tile_height=h // k,
                            tile_width=w // k)
