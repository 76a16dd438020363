"""MSE versus N: why the proxy estimate is better than the MSE of one averaged image.

For k = 2..N, from the first k runs:

- the *naive* MSE of their mean against the reference, ``mean_pixels (Ybar_k - Y_ref)^2``, which
  depends on the particular runs and wanders;
- the *proxy* estimate of E(MSE) of that mean, the variance part of METHOD.md section 4,
  ``Vhat_k = 1/(k (k-1) s^2) sum_n sum_pixels (Y_n - Ybar_k)^2``, which converges smoothly;
- the 1/k line through the full-N estimate, ``Vhat_N N / k``, for a descriptor with a band that
  shows the uncertainty of that estimate: the line times ``[mse_ci95[0] / mse, mse_ci95[1] / mse]``,
  the descriptor's relative mse interval;
- for the test integrand with known variance, the closed form ``sigma^2 / k``.

A proxy curve has slope -1 by construction (the sample variance of k runs divided by k): it cannot
reveal another convergence rate; a convergence study (runs at several budgets) does that.

Values are in image units (not per second): this is the MSE of the combined render of k runs.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np
from matplotlib.ticker import FixedLocator, FuncFormatter, LogLocator, NullFormatter

from lterror.ensemble import RELATIVE_EPSILON
from lterror.errors import InputError
from lterror.report._runs import reference_plane, run_plane
from lterror.report._style import OKABE_ITO, figure_format, plain, plt, save_figure, style

#: the test integrand of METHOD.md section 5: f(u) = 1 / (u + EPS), u uniform on [0, 1)
INTEGRAND_EPS = 1e-4
INTEGRAND_VALUE = math.log((1.0 + INTEGRAND_EPS) / INTEGRAND_EPS)  # ln 10001
# E[f^2] = int_0^1 (u + eps)^-2 du = 1/eps - 1/(1 + eps)
INTEGRAND_VARIANCE = 1.0 / INTEGRAND_EPS - 1.0 / (1.0 + INTEGRAND_EPS) - INTEGRAND_VALUE ** 2


@dataclass(frozen=True)
class MseVsN:
    """The curves of an MSE-versus-N plot, all indexed by ``k`` (2..N).

    Attributes
    ----------
    k : numpy.ndarray
        Number of runs averaged.
    naive : numpy.ndarray or None
        MSE of the mean of the first k runs against the reference; None without one (against the
        mean of all N runs it would only fall to 0 at k = N).
    proxy : numpy.ndarray
        Proxy estimate Vhat_k of the expected MSE of that mean, from the same k runs.
    line : numpy.ndarray
        ``proxy[-1] * N / k``: the 1/k line through the full-N estimate.
    closed_form : numpy.ndarray or None
        ``sigma^2 / k`` where the variance is known (the test integrand).
    title : str
        What was measured.
    line_band : numpy.ndarray or None
        ``2 x len(k)``: the uncertainty of the N-run estimate around :attr:`line`, the line times
        the descriptor's relative 95 % mse interval (:func:`descriptor_curves`); None otherwise.
    """

    k: np.ndarray
    naive: np.ndarray | None
    proxy: np.ndarray
    line: np.ndarray
    closed_form: np.ndarray | None
    title: str
    line_band: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.k[-1])


def curves_from_runs(runs: Iterable[np.ndarray], reference: np.ndarray | None, *, title: str = "",
                     closed_form_variance: float | None = None) -> MseVsN:
    """Compute the curves from runs given one at a time (streamed: memory is three images).

    Parameters
    ----------
    runs : iterable of array_like
        The runs' analysis planes (any shape, all the same), in order.
    reference : array_like or None
        The true value of each pixel; None: the proxy curve only (it needs no reference).
    title : str, optional
        Stored in the result (plot title).
    closed_form_variance : float, optional
        Known per-run variance (per pixel, averaged): adds ``sigma^2 / k``.
    """
    ref = None if reference is None else np.asarray(reference, dtype=np.float64)
    mean = m2 = None
    naive, proxy = [], []
    k = 0
    for run in runs:
        x = np.asarray(run, dtype=np.float64)
        if mean is None:
            mean, m2 = np.zeros_like(x), np.zeros_like(x)
        expected = mean.shape if ref is None else ref.shape
        if x.shape != expected:
            raise InputError(f"run {k} has shape {x.shape}, " + (f"run 0 {expected}" if ref is None else
                                                                 f"the reference {expected}"))
        k += 1
        delta = x - mean  # Welford: stable running mean and sum of squared deviations
        mean += delta / k
        m2 += delta * (x - mean)
        if k >= 2:
            if ref is not None:
                naive.append(float(np.mean((mean - ref) ** 2)))
            proxy.append(float(np.mean(m2) / ((k - 1) * k)))
    if k < 2:
        raise InputError(f"MSE versus N needs at least 2 runs, got {k}")
    ks = np.arange(2, k + 1, dtype=np.float64)
    proxy_a = np.array(proxy)
    closed = None if closed_form_variance is None else closed_form_variance / ks
    return MseVsN(k=ks, naive=None if ref is None else np.array(naive), proxy=proxy_a,
                  line=proxy_a[-1] * k / ks, closed_form=closed, title=title)


def integrand_curves(*, runs: int = 1000, samples: int = 1000, seed: int = 1) -> MseVsN:
    """The test integrand f(u) = 1/(u + 0.0001), u uniform on [0, 1), integral ln 10001.

    Each run is the mean of ``samples`` evaluations of f (a one-pixel "image"); its variance is
    known in closed form: ``(1/eps - 1/(1 + eps) - ln^2 10001) / samples`` (about 9914 / samples).

    Parameters
    ----------
    runs : int, optional
        N, the number of runs (at least 2).
    samples : int, optional
        Samples per run.
    seed : int, optional
        Seed of the uniform samples.
    """
    if runs < 2 or samples < 1:
        raise InputError(f"--runs must be >= 2 and --samples >= 1 (got {runs} and {samples})")
    rng = np.random.default_rng(seed)
    u = rng.random((runs, samples))
    values = (1.0 / (u + INTEGRAND_EPS)).mean(axis=1)
    title = (f"f(u) = 1/(u + 0.0001), integral ln 10001 = {INTEGRAND_VALUE:.5f}; "
             f"{samples} sample{'s' if samples > 1 else ''} per run, seed {seed}")
    return curves_from_runs((v[None] for v in values), np.array([INTEGRAND_VALUE]), title=title,
                            closed_form_variance=INTEGRAND_VARIANCE / samples)


def descriptor_curves(desc, *, reference: str | os.PathLike | None = None,
                      proxy_only: bool = False) -> MseVsN:
    """Curves for the runs a descriptor lists, against its reference (or ``reference``).

    Parameters
    ----------
    desc : Descriptor
        The curves the analysis stored in it (``mse_vs_n_*``, at k = 2, 3, 4, 6, 8, 11, ...); for a
        descriptor without them, or with another ``reference``, its runs are read again, one at a
        time, in the descriptor's order (every k).
    reference : path-like, optional
        The truth; default the descriptor's own reference.
    proxy_only : bool, optional
        Without a reference, give the proxy curve alone (``naive`` None) instead of refusing;
        relative errors are then relative to the mean image, as in the descriptor.

    Raises
    ------
    InputError
        Neither the descriptor nor the caller gives a reference (the naive MSE needs the truth)
        and ``proxy_only`` is false, or a run file is missing.
    """
    ref_path = reference if reference is not None else getattr(desc, "reference", "mean")
    refless = ref_path is None or str(ref_path) == "mean"
    if refless and not proxy_only:
        raise InputError(f"descriptor {desc.name!r} was computed without a reference; MSE versus N "
                         "compares with the truth: pass --reference REF.exr (for the example "
                         "ensemble, its known truth image), or --proxy-only for the proxy curve alone")
    stored = _stored_curves(desc, proxy_only=refless) if reference is None else None
    if stored is not None:
        return stored
    y_ref = reference_plane(desc, None if refless else ref_path)
    relative = getattr(desc, "error", "absolute") == "relative"
    scale = 1.0 / (y_ref + RELATIVE_EPSILON) if relative else 1.0

    planes = (run_plane(desc, i, needed_for="MSE versus N") * scale for i in range(len(desc.runs)))
    if refless:
        curves = curves_from_runs(planes, None, title=f"{desc.name}, no reference: proxy only")
    else:
        curves = curves_from_runs(planes, y_ref * scale, title=f"{desc.name}, reference {Path(ref_path).name}")
    band = relative_interval(desc)
    if band is None:
        return curves
    return dataclasses.replace(curves, line_band=np.stack([curves.line * band[0], curves.line * band[1]]))


def _stored_curves(desc, *, proxy_only: bool) -> MseVsN | None:
    """The curves the analysis stored in the descriptor (``mse_vs_n_*``: no run is read), or None
    for a descriptor written before they were. ``proxy_only``: the descriptor has no reference
    (its naive curve would be against the mean of all its runs)."""
    k = getattr(desc, "mse_vs_n_k", None)
    proxy = getattr(desc, "mse_vs_n_proxy", None)
    naive = None if proxy_only else getattr(desc, "mse_vs_n_naive", None)
    if k is None or proxy is None or (not proxy_only and naive is None) or len(k) == 0:
        return None
    k = np.asarray(k, dtype=np.float64)
    proxy = np.asarray(proxy, dtype=np.float64)
    title = (f"{desc.name}, no reference: proxy only" if proxy_only
             else f"{desc.name}, reference {Path(str(desc.reference)).name}")
    curves = MseVsN(k=k, naive=None if naive is None else np.asarray(naive, dtype=np.float64), proxy=proxy,
                    line=proxy[-1] * k[-1] / k, closed_form=None, title=title)
    band = relative_interval(desc)
    if band is None:
        return curves
    return dataclasses.replace(curves, line_band=np.stack([curves.line * band[0], curves.line * band[1]]))


def relative_interval(desc) -> tuple[float, float] | None:
    """``(mse_ci95[0] / mse, mse_ci95[1] / mse)``: the descriptor's mse interval relative to its mse,
    which scales the 1/k line into the band of the N-run estimate's uncertainty (None for mse 0)."""
    mse = float(desc.mse)
    lo, hi = (float(x) for x in desc.mse_ci95)
    if not (mse > 0 and np.isfinite(lo) and np.isfinite(hi)):
        return None
    return lo / mse, hi / mse


def _plain_number(v: float, _pos) -> str:
    """A tick label (a module-level function: figures are pickled to the process that saves them)."""
    return f"{v:g}"


def mse_vs_n_figure(curves: MseVsN, *, width: float = 5.0, height: float = 3.4):
    """Log-log plot of the curves; returns the matplotlib Figure (lines have gids ``mse-naive`` ...)."""
    # N = 2 gives one point per curve, N = 3 two: markers, or a lone point would not be drawn at all
    dots = {"marker": "o", "markersize": 3.5} if len(curves.k) < 4 else {}
    with style():
        fig, ax = plt.subplots(figsize=(width, height), layout="constrained")
        # the naive curve on top (thin), so that it stays visible where the two coincide
        ax.loglog(curves.k, curves.proxy, color=OKABE_ITO[0], linewidth=2.0, zorder=2,
                  label="proxy estimate of E(MSE) from the first k runs", gid="mse-proxy", **dots)
        if curves.naive is not None:
            ax.loglog(curves.k, curves.naive, color=OKABE_ITO[1], linewidth=0.9, zorder=3,
                      label="MSE of the mean of the first k runs (vs. truth)", gid="mse-naive", **dots)
        ax.loglog(curves.k, curves.line, color="0.2", linewidth=1.0, linestyle="--",
                  label=f"1/k line from the estimate at N = {curves.n}", gid="mse-line")
        if curves.closed_form is not None:
            ax.loglog(curves.k, curves.closed_form, color=OKABE_ITO[2], linewidth=1.2, linestyle=":",
                      label="closed form σ²/k", gid="mse-closed-form", **dots)
        if curves.line_band is not None:
            _draw_band(ax, curves)
        # few points: a tick at each k; else plain numbers at 1-2-5 steps (the default labels minor
        # ticks as 3x10^0 over short ranges)
        ax.xaxis.set_major_locator(FixedLocator(curves.k) if dots else LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
        ax.xaxis.set_major_formatter(FuncFormatter(_plain_number))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("k (runs averaged)")
        ax.set_ylabel("MSE of the combined render")
        # k runs from 2 to N; for N = 2 a range around the one point (2 to 2 is a singular axis)
        ax.set_xlim(*((2, curves.n) if curves.n > 2 else (1.5, 3.0)))
        ax.grid(True, which="major", color="0.9", linewidth=0.6)
        ax.set_axisbelow(True)
        ax.legend(loc="lower left", frameon=False)
        if curves.title:
            ax.set_title(plain(f"{curves.title}; N = {curves.n}"), fontsize=8)
    return fig


BAND_LABEL = "95 % interval of the N-run estimate (its mse interval, relative)"


def _draw_band(ax, curves: MseVsN) -> None:
    """The uncertainty of the N-run estimate around the 1/k line (gid ``mse-line-band``): a shaded
    band, or error bars where there are too few points for one. A lower end at 0 (the mse interval
    is clipped there) reaches down to the bottom of the axes."""
    low, high = (np.asarray(b, dtype=np.float64) for b in curves.line_band)
    clipped = not np.all(low > 0)
    if clipped:
        bottom, top = ax.get_ylim()
        low = np.where(low > 0, low, bottom)
    if len(curves.k) < 2:
        ax.errorbar(curves.k, curves.line, yerr=[curves.line - low, high - curves.line], fmt="none",
                    ecolor="0.2", alpha=0.5, capsize=3, linewidth=1.0, label=BAND_LABEL, gid="mse-line-band")
    else:
        ax.fill_between(curves.k, low, high, color="0.2", alpha=0.12, linewidth=0, zorder=1,
                        label=BAND_LABEL, gid="mse-line-band")
    if clipped:
        ax.set_ylim(bottom, max(top, float(np.max(high))))


def plot_mse_vs_n(curves: MseVsN, *, out: str | os.PathLike) -> Path:
    """Write the MSE-versus-N plot to ``out`` (.svg, .pdf or .png); return its path."""
    figure_format(out)
    return save_figure(mse_vs_n_figure(curves), out)
