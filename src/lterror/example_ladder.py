"""A synthetic budget ladder with known convergence rates per frequency band.

Each run is a known image plus three independent Gaussian noise fields, each confined in the
Fourier domain to an annulus that lies inside one of :func:`lterror.convergence.band_slices`'s
bands (low, mid, high), whose variance at a run of T seconds is ``T**-alpha`` for that band's
``alpha``. The fitted rates of :func:`lterror.convergence` are checked against these (tests,
``benchmarks/convergence.py``); with ``bias`` a fixed low-frequency pattern, falling as
``T**-bias_alpha`` in power, is added to every run, so that a reference (the known image) sees a
squared bias of known rate.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["LADDER_RATES", "ladder_descriptors", "ladder_runs"]

#: the rates of the low, mid and high components (low falls as T^-0.4, the others as 1/T and T^-0.7)
LADDER_RATES = {"low": 0.4, "mid": 0.7, "high": 1.0}
#: the annuli (radius in FFT bins, of a 32 x 32 region) of each component: inside the bands'
#: bins (1-5, 6-10, 11-15) with a margin for the radial average's bilinear interpolation
_ANNULI = {"low": (1.0, 3.6), "mid": (7.0, 9.6), "high": (12.0, 15.0)}


def _masks(size: int) -> dict[str, np.ndarray]:
    k = np.fft.fftfreq(size) * size
    r = np.hypot(*np.meshgrid(k, k, indexing="ij"))
    scale = size / 32.0
    return {b: (r >= lo * scale) & (r <= hi * scale) for b, (lo, hi) in _ANNULI.items()}


def ladder_runs(seconds: float, n: int, *, size: int = 32, rates: dict | None = None, bias: float = 0.0,
                bias_alpha: float = 0.5, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` runs of ``seconds`` each: ``(runs (n, size, size), truth (size, size))``.

    Each component's pixel variance is ``T**-alpha`` (T in seconds); ``bias`` is the pixel RMS
    of the fixed bias pattern at T = 1, whose power falls as ``T**-bias_alpha``.
    """
    rates = dict(LADDER_RATES if rates is None else rates)
    masks = _masks(size)
    yy, xx = np.mgrid[0:size, 0:size] / size
    truth = 1.0 + 0.3 * np.sin(2 * np.pi * xx) * np.cos(2 * np.pi * yy)
    out = np.empty((n, size, size))
    for i in range(n):
        img = truth.copy()
        for band, alpha in rates.items():
            field = np.fft.ifft2(np.fft.fft2(rng.standard_normal((size, size))) * masks[band]).real
            field /= np.sqrt(masks[band].mean())  # unit pixel variance
            img += field * seconds ** (-alpha / 2.0)
        out[i] = img
    if bias:
        pattern = np.cos(2 * np.pi * 2 * xx) * np.cos(2 * np.pi * 1 * yy) * np.sqrt(2) * 2 / np.sqrt(2)
        pattern /= np.sqrt(np.mean(pattern ** 2))
        out += bias * pattern * seconds ** (-bias_alpha / 2.0)
    return out, truth


def ladder_descriptors(*, multiples=(1, 2, 4, 8), n: int = 16, seconds: float = 1.0, size: int = 32,
                       rates: dict | None = None, reference: bool = False, bias: float = 0.0,
                       bias_alpha: float = 0.5, seed: int = 0, name: str = "synthetic") -> list:
    """The descriptors of a synthetic ladder, one per rung (with ``rung`` set as a study's are).

    Rung ``m`` has ``n`` runs of ``m * seconds`` seconds at ``m`` spp; with ``reference`` the
    known image is the reference, else the mean of the runs.
    """
    from lterror.analysis import analyze
    from lterror.naming import rung_label

    rng = np.random.default_rng(seed)
    out = []
    for m in multiples:
        t = float(m) * seconds
        runs, truth = ladder_runs(t, n, size=size, rates=rates, bias=bias, bias_alpha=bias_alpha, rng=rng)
        label = rung_label(name, m)
        d = analyze(list(runs.astype(np.float64)), spp=float(m), seconds=t, name=label, workers=1,
                    reference=truth if reference else None)
        out.append(dataclasses.replace(d, scene="synthetic", algorithm=label,
                                       rung={"ladder": name, "multiple": int(m), "spp": float(m),
                                             "target_seconds": None, "seconds": t}))
    return out
