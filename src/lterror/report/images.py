"""Image figures: SDpp side by side, covariance, tone-mapped mean image, best/median/worst runs.

Scales are shared per scene so that algorithms can be compared panel by panel: SDpp from 0 to a
high percentile of all algorithms' SDpp (perceptually uniform ``magma`` map, values above are
clipped and the colour bar says so); covariance and error images on a symmetric diverging map
centred at 0. The mean image is only for orientation and is tone-mapped: multiplied by 2^EV
(``exposure``, automatic unless given) and encoded with the sRGB transfer function, clipped to 1.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.ticker import FuncFormatter

from lterror.errors import InputError
from lterror.region import Region
from lterror.report._runs import error_image, reference_plane
from lterror.report._style import figure_format, plain, plt, save_figure, style
from lterror.report.plots import check_same_region

SDPP_CMAP = "magma"
SIGNED_CMAP = "RdBu_r"
#: percentile of the pooled pixel values that sets the top of a shared scale (robust to fireflies)
SCALE_PERCENTILE = 99.5
PANEL_INCHES = 2.1


def _signed_label(v: float, _pos) -> str:
    return "0" if v == 0 else f"{v:.2g}".replace("-", "\u2212")


# a module-level function, not a lambda: figures are pickled to the process that saves them
_SIGNED_FORMAT = FuncFormatter(_signed_label)
MAX_COLUMNS = 4


def _grid(count: int, *, colorbar: bool = True):
    cols = min(count, MAX_COLUMNS)
    rows = math.ceil(count / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(PANEL_INCHES * cols + (0.7 if colorbar else 0.1),
                                                  PANEL_INCHES * rows + 0.35),
                             layout="constrained", squeeze=False)
    flat = list(axes.ravel())
    for ax in flat[count:]:
        ax.set_visible(False)
    for ax in flat:
        ax.set_xticks([])
        ax.set_yticks([])
        for spine in ax.spines.values():  # a full thin frame (the plot style hides top and right)
            spine.set_visible(True)
            spine.set_linewidth(0.5)
    return fig, axes, flat[:count]


def _robust_max(arrays, *, absolute: bool = False) -> float:
    pooled = np.concatenate([np.abs(np.ravel(a)) if absolute else np.ravel(a) for a in arrays])
    pooled = pooled[np.isfinite(pooled)]
    if pooled.size == 0:
        return 1.0
    v = float(np.percentile(pooled, SCALE_PERCENTILE))
    if not v > 0:
        v = float(np.max(pooled)) if np.max(pooled) > 0 else 1.0
    return v


def _extend(arrays, vmax: float, *, signed: bool) -> str:
    top = max(float(np.nanmax(np.abs(a) if signed else a)) for a in arrays)
    if top <= vmax:
        return "neither"
    return "both" if signed else "max"


def sdpp_figure(descriptors: Sequence, *, vmax: float | None = None, title: str | None = None):
    """SDpp of each algorithm side by side on one scale with a colour bar.

    Parameters
    ----------
    descriptors : sequence of Descriptor
        One per algorithm, same region size.
    vmax : float, optional
        Top of the scale; default: the 99.5th percentile of all algorithms' SDpp pooled.
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
    """
    descriptors = list(descriptors)
    if not descriptors:
        raise InputError("no descriptors: nothing to show")
    check_same_region(descriptors)
    images = [np.asarray(d.sdpp, dtype=float) for d in descriptors]
    top = vmax if vmax is not None else _robust_max(images)
    with style():
        fig, _, axes = _grid(len(images))
        for ax, d, img in zip(axes, descriptors, images):
            im = ax.imshow(img, cmap=SDPP_CMAP, vmin=0.0, vmax=top)
            ax.set_title(plain(d.name))
        cb = fig.colorbar(im, ax=axes, shrink=0.85, extend=_extend(images, top, signed=False))
        cb.set_label("SDpp (time-normalised)")
        if title:
            fig.suptitle(plain(title))
    return fig


def covariance_figure(descriptors: Sequence, *, vmax: float | None = None, title: str | None = None):
    """Covariance images (each pixel's share of the mse's variance) on one symmetric scale.

    Red pixels raise the variance of the per-run MSE, blue ones lower it; the pixel mean of each
    image is that algorithm's ``mse_variance``.
    """
    descriptors = list(descriptors)
    if not descriptors:
        raise InputError("no descriptors: nothing to show")
    check_same_region(descriptors)
    images = [np.asarray(d.covariance, dtype=float) for d in descriptors]
    top = vmax if vmax is not None else _robust_max(images, absolute=True)
    with style():
        fig, _, axes = _grid(len(images))
        for ax, d, img in zip(axes, descriptors, images):
            im = ax.imshow(img, cmap=SIGNED_CMAP, vmin=-top, vmax=top)
            ax.set_title(plain(d.name))
        cb = fig.colorbar(im, ax=axes, shrink=0.85, extend=_extend(images, top, signed=True))
        cb.set_label("covariance (share of mse variance)")
        cb.formatter = _SIGNED_FORMAT  # tick labels carry their exponent: no offset text over the title
        if title:
            fig.suptitle(plain(title))
    return fig


def srgb(linear: np.ndarray) -> np.ndarray:
    """The sRGB transfer function (IEC 61966-2-1) of values clipped to [0, 1]."""
    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def auto_exposure(image: np.ndarray) -> float:
    """Exposure in EV (stops) that maps the log-average luminance to 0.18 (middle grey).

    The log average (geometric mean, Reinhard et al. 2002) is not dominated by a small bright light
    source the way a high percentile is, so the lit scene, not the emitter, sets the exposure.
    """
    img = np.asarray(image, dtype=np.float64)
    y = img[..., 0] if img.shape[-1] == 1 else img[..., :3] @ np.array([0.212671, 0.715160, 0.072169])
    y = y[np.isfinite(y) & (y > 0)]
    if y.size == 0:
        return 0.0
    key = float(np.exp(np.mean(np.log(y + 1e-6 * float(np.max(y))))))
    return float(np.log2(0.18 / key)) if key > 0 else 0.0


def tonemap(image: np.ndarray, *, exposure: float | None = None) -> tuple[np.ndarray, float]:
    """Display version of a linear image: ``srgb(image * 2**exposure)`` as 8-bit RGB.

    Returns
    -------
    (rgb, exposure) : tuple
        ``uint8`` array ``(H, W, 3)`` and the exposure used (EV).
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 2:
        img = img[..., None]
    ev = auto_exposure(img) if exposure is None else float(exposure)
    out = srgb(np.nan_to_num(img * 2.0 ** ev, nan=0.0, posinf=1.0, neginf=0.0))
    if out.shape[-1] == 1:
        out = np.repeat(out, 3, axis=-1)
    return np.round(out[..., :3] * 255.0).astype(np.uint8), ev


def mean_image_figure(descriptors: Sequence, *, exposure: float | None = None, title: str | None = None):
    """The mean image of each algorithm, tone-mapped with one exposure; the region outlined.

    The exposure (automatic from the first descriptor unless given) and the sRGB encoding are stated
    in the figure.
    """
    descriptors = list(descriptors)
    if not descriptors:
        raise InputError("no descriptors: nothing to show")
    ev = auto_exposure(np.asarray(descriptors[0].mean_image)) if exposure is None else float(exposure)
    with style():
        fig, _, axes = _grid(len(descriptors), colorbar=False)
        for ax, d in zip(axes, descriptors):
            rgb, _ = tonemap(d.mean_image, exposure=ev)
            ax.imshow(rgb)
            ax.set_title(plain(d.name))
            reg = Region.of_descriptor(d)
            h, w = rgb.shape[:2]
            if getattr(d, "region", None) and reg.mode != "full" and (reg.height < h or reg.width < w):
                ax.add_patch(plt.Rectangle((reg.left - 0.5, reg.top - 0.5), reg.width, reg.height,
                                           fill=False, edgecolor="#56B4E9", linewidth=0.8, linestyle="--"))
        fig.suptitle(plain(title + "; " if title else "") + f"mean of the runs, exposure {ev:+.1f} EV, sRGB, clipped",
                     fontsize=8)
    return fig


def outlier_runs(desc) -> list[tuple[str, int]]:
    """``[("best", i), ("median", j), ("worst", k)]``: run indices (input order) by m_n."""
    from lterror.analysis.statistics import extreme_runs  # the analysis stores these three

    return list(zip(("best", "median", "worst"), extreme_runs(desc.mse_per_run)))


def outlier_figure(desc, *, reference: str | os.PathLike | None = None, vmax: float | None = None):
    """Error images E_n of the best, median and worst run (by m_n), on one symmetric scale.

    The analysis stores these three images in the descriptor (``run_errors``); for a descriptor
    without them (or with another ``reference``) the runs are read from the paths it lists. The
    reference is the descriptor's (its own or the mean image), so that the error shown is the one
    the descriptor measured.

    Raises
    ------
    InputError
        A run file is missing or differs in size.
    """
    picks = outlier_runs(desc)
    stored = getattr(desc, "run_errors", None)
    if reference is None and stored is not None and \
            [int(i) for i in getattr(desc, "run_errors_index", [])] == [i for _, i in picks]:
        errors = [np.asarray(e, dtype=np.float64) for e in stored]  # stored by the analysis: no run read
    else:
        y_ref = reference_plane(desc, reference)
        errors = [error_image(desc, i, y_ref) for _, i in picks]
    top = vmax if vmax is not None else _robust_max(errors, absolute=True)
    m = np.asarray(desc.mse_per_run, dtype=float)
    with style():
        fig, _, axes = _grid(3)
        for ax, (kind, i), err in zip(axes, picks, errors):
            im = ax.imshow(err, cmap=SIGNED_CMAP, vmin=-top, vmax=top)
            ax.set_title(f"{kind}: run {i}, m = {m[i]:.3g}")
        cb = fig.colorbar(im, ax=axes, shrink=0.85, extend=_extend(errors, top, signed=True))
        cb.formatter = _SIGNED_FORMAT
        cb.set_label("error (time-normalised)" + (", relative" if desc.error == "relative" else ""))
        fig.suptitle(plain(desc.name), fontsize=9)
    return fig


def plot_sdpp(descriptors: Sequence, *, out: str | os.PathLike, **kwargs) -> Path:
    """Write :func:`sdpp_figure` to ``out`` (.svg, .pdf, .png)."""
    figure_format(out)
    return save_figure(sdpp_figure(descriptors, **kwargs), out)


def plot_covariance(descriptors: Sequence, *, out: str | os.PathLike, **kwargs) -> Path:
    """Write :func:`covariance_figure` to ``out``."""
    figure_format(out)
    return save_figure(covariance_figure(descriptors, **kwargs), out)


def plot_mean_images(descriptors: Sequence, *, out: str | os.PathLike, **kwargs) -> Path:
    """Write :func:`mean_image_figure` to ``out``."""
    figure_format(out)
    return save_figure(mean_image_figure(descriptors, **kwargs), out)


def plot_outliers(desc, *, out: str | os.PathLike, **kwargs) -> Path:
    """Write :func:`outlier_figure` to ``out``."""
    figure_format(out)
    return save_figure(outlier_figure(desc, **kwargs), out)
