"""Figures of where in the image (issue 15): the winner map, the bias map, the 2D error spectrum and
the local ESE, from descriptors alone (:mod:`lterror.maps`).

The winner and bias maps are three colours over the tone-mapped mean image of the analysis region
(shown in grey so that the colours stand out): A better / B better / no evidence, or mean above /
below the reference / no evidence, with the share of the region each covers. The 2D spectrum is
drawn on a log scale with the frequency axes in cycles per pixel; the local ESE as the tiles'
low- to high-frequency power ratio on a log scale centred on 1 (white error).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from matplotlib.colors import LogNorm
from matplotlib.patches import Patch

from lterror.errors import InputError
from lterror.report._runs import region_slice
from lterror.report._style import plain, plt, style

#: A better, B better (winner map); above, below the reference (bias map): Okabe-Ito blue and vermillion
FIRST, SECOND = "#0072B2", "#D55E00"
PANEL = 2.6


def _grey_region(d) -> np.ndarray:
    """The region of the descriptor's mean image, tone-mapped, as grey (H x W x 3 floats in [0, 1])."""
    from lterror.report.images import tonemap

    img = np.asarray(d.mean_image)
    rows, cols = region_slice(d, img.shape)
    rgb, _ = tonemap(img[rows, cols])
    grey = rgb.astype(np.float64).mean(axis=-1) / 255.0
    return np.repeat((0.25 + 0.6 * grey)[..., None], 3, axis=-1)


def _overlay(ax, background: np.ndarray, labels: np.ndarray) -> None:
    """``labels`` (+1: FIRST, -1: SECOND, 0: none) as opaque-ish colours over ``background``."""
    ax.imshow(background)
    colours = np.zeros((*labels.shape, 4))
    colours[labels == 1] = (*_rgb(FIRST), 0.75)
    colours[labels == -1] = (*_rgb(SECOND), 0.75)
    ax.imshow(colours)
    ax.set_xticks([])
    ax.set_yticks([])


def _rgb(hex_colour: str) -> tuple[float, float, float]:
    return tuple(int(hex_colour[i:i + 2], 16) / 255.0 for i in (1, 3, 5))


def winner_figure(a, b, *, fdr: float = 0.05, result=None):
    """The winner map of descriptors ``a`` and ``b`` (:func:`lterror.maps.winner_map`): the three-colour
    map over the mean image with each algorithm's share, and ``log2(V_a / V_b)`` beside it."""
    from lterror.maps import winner_map

    r = result if result is not None else winner_map(a, b, fdr=fdr)
    with style():
        fig, (left, right) = plt.subplots(1, 2, figsize=(2 * PANEL + 1.0, PANEL + 0.9), layout="constrained")
        _overlay(left, _grey_region(a), r.winner)
        left.set_title(plain(f"lower error: {a.name} {r.share_a:.0%}, {b.name} {r.share_b:.0%}"), fontsize=8)
        left.legend(handles=[Patch(color=FIRST, label=plain(f"{a.name} better")),
                             Patch(color=SECOND, label=plain(f"{b.name} better")),
                             Patch(facecolor="#bbbbbb", label="no evidence")],
                    loc="upper center", bbox_to_anchor=(0.5, -0.02), ncol=3, fontsize=7, frameon=False)
        ratio = np.asarray(r.log_ratio, dtype=np.float64) / np.log(2.0)  # log2 of the variance ratio
        finite = ratio[np.isfinite(ratio)]
        top = float(np.percentile(np.abs(finite), 99)) if finite.size else 1.0
        top = top if top > 0 else 1.0
        im = right.imshow(np.clip(ratio, -top, top), cmap="RdBu_r", vmin=-top, vmax=top)
        right.set_xticks([])
        right.set_yticks([])
        right.set_title(plain(f"log2 of error variance, {a.name} / {b.name}"), fontsize=8)
        fig.colorbar(im, ax=right, shrink=0.8)
        note = f"per-pixel Welch test, false discovery rate {r.fdr:.0%} (Benjamini-Hochberg)"
        if r.means_disagree:
            note += f"; the mean images differ in {r.mean_disagreement:.0%} of the pixels: variance is not error"
        fig.suptitle(plain(note), fontsize=7)
    return fig


def bias_figure(descriptors: Sequence, *, fdr: float = 0.05):
    """Each descriptor's bias map (:func:`lterror.maps.bias_map`) over its mean image."""
    from lterror.maps import bias_map

    ds = list(descriptors)
    if not ds:
        raise InputError("no descriptors: nothing to show")
    with style():
        fig, axes = plt.subplots(1, len(ds), figsize=(PANEL * len(ds) + 0.2, PANEL + 0.8), layout="constrained",
                                 squeeze=False)
        for ax, d in zip(axes[0], ds):
            m = bias_map(d, fdr=fdr)
            _overlay(ax, _grey_region(d), m.significant)
            ax.set_title(plain(f"{d.name}: {m.share:.1%} of pixels biased"), fontsize=8)
        axes[0][0].legend(handles=[Patch(color=FIRST, label="mean above the reference"),
                                   Patch(color=SECOND, label="mean below")],
                          loc="upper left", bbox_to_anchor=(0.0, -0.02), ncol=2, fontsize=7, frameon=False)
        fig.suptitle(f"per-pixel t test of the mean against the reference, false discovery rate {fdr:.0%}", fontsize=7)
    return fig


def spectrum_2d_figure(descriptors: Sequence):
    """Each descriptor's mean 2D error power spectrum (``spectrum_2d``) on one log scale, DC in the
    centre, frequencies in cycles per pixel; the title gives the axes-over-diagonals power of the
    highest band (:func:`lterror.maps.anisotropy`)."""
    ds = list(descriptors)
    spectra = []
    for d in ds:
        s = getattr(d, "spectrum_2d", None)
        if s is None:
            raise InputError(f"descriptor {d.name!r} has no spectrum_2d (written by an earlier lterror); analyse "
                             "the runs again with `lterror analyze`")
        spectra.append(np.asarray(s, dtype=np.float64))
    positive = np.concatenate([s[s > 0].ravel() for s in spectra]) if spectra else np.array([1.0])
    lo, hi = (float(np.percentile(positive, 1)), float(positive.max())) if positive.size else (1e-3, 1.0)
    norm = LogNorm(vmin=max(lo, hi * 1e-8), vmax=hi)
    with style():
        fig, axes = plt.subplots(1, len(ds), figsize=(PANEL * len(ds) + 0.8, PANEL + 0.5), layout="constrained",
                                 squeeze=False)
        for ax, d, s in zip(axes[0], ds, spectra):
            h, w = s.shape
            extent = (-0.5 - 0.5 / w, 0.5 - 1.5 / w, 0.5 - 1.5 / h, -0.5 - 0.5 / h)
            im = ax.imshow(np.clip(s, norm.vmin, None), norm=norm, cmap="magma", extent=extent)
            ax.set_xlabel("horizontal frequency (cycles/pixel)", fontsize=7)
            ax.set_ylabel("vertical frequency", fontsize=7)
            bands = getattr(d, "anisotropy", None) or []
            top = bands[-1].get("axes_over_diagonals") if bands else None
            ax.set_title(plain(d.name + ("" if top is None else f"; axes/diagonals {top:.2f}")), fontsize=8)
        fig.colorbar(im, ax=list(axes[0]), shrink=0.8, label="mean error power")
    return fig


def local_ese_figure(descriptors: Sequence):
    """Each descriptor's local ESE (:func:`lterror.maps.local_ese`): the tiles' low- to high-frequency
    power ratio, over the region, on a log scale centred on 1 (white error); red tiles are blotchy."""
    from lterror.maps import local_ese

    ds = list(descriptors)
    local = [local_ese(d) for d in ds]
    ratios = np.concatenate([lo.ratio[np.isfinite(lo.ratio) & (lo.ratio > 0)].ravel() for lo in local])
    span = float(np.max(np.abs(np.log2(ratios)))) if ratios.size else 1.0
    span = max(span, 1.0)
    norm = LogNorm(vmin=2.0 ** -span, vmax=2.0 ** span)
    with style():
        fig, axes = plt.subplots(1, len(ds), figsize=(PANEL * len(ds) + 0.8, PANEL + 0.4), layout="constrained",
                                 squeeze=False)
        for ax, d, lo in zip(axes[0], ds, local):
            ax.imshow(_grey_region(d))
            k = lo.tiles
            extent = (-0.5, k * lo.tile_width - 0.5, k * lo.tile_height - 0.5, -0.5)
            im = ax.imshow(lo.ratio, norm=norm, cmap="RdBu_r", alpha=0.8, extent=extent)
            for (i, j), v in np.ndenumerate(lo.ratio):
                ax.text((j + 0.5) * lo.tile_width - 0.5, (i + 0.5) * lo.tile_height - 0.5, f"{v:.2g}",
                        ha="center", va="center", fontsize=6)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(plain(d.name), fontsize=8)
        fig.colorbar(im, ax=list(axes[0]), shrink=0.8, label="low / high frequency power")
        fig.suptitle(f"local ESE in {local[0].tiles} x {local[0].tiles} tiles: 1 is white error, above is blotchy",
                     fontsize=7)
    return fig


# -- the report's section (templates/maps.html; the hook in report/html.py) --------------------------

def section_figures(folder: str, descriptors: Sequence) -> dict[str, tuple[str, tuple[str, ...]]]:
    """The files this part of a report section may write: key -> (base path, suffixes)."""
    from lterror.naming import slugify

    figs = {"spectrum-2d": (f"{folder}/spectrum-2d", (".png", ".pdf")), "local-ese": (f"{folder}/local-ese", (".png",)),
            "bias": (f"{folder}/bias", (".png",))}
    for i, d in enumerate(descriptors):
        figs[f"winner-{i}"] = (f"{folder}/winner-{i:02d}-{slugify(d.name)}", (".png", ".pdf"))
    return figs


def section_context(descriptors: Sequence, rows: Sequence, save, figure) -> dict:
    """Data for templates/maps.html: each algorithm's winner map against the best one of the table
    (``rows`` of :func:`lterror.report.compare.compare`), the bias maps (with a reference), the 2D
    spectra with their anisotropy and the local ESE. ``save(fig, key)`` writes a figure and returns its
    paths, ``figure(path, alt, extra)`` makes a figure's context. What a descriptor lacks (written
    by an earlier lterror) is said, not drawn."""
    from lterror.errors import LterrorError
    from lterror.maps import winner_map

    ds = list(descriptors)
    ctx: dict = {"winners": [], "missing": [], "bias": None, "spectrum": None, "local": None, "anisotropy": []}
    if not ds:
        return ctx
    best_name = min(rows, key=lambda r: r.ratio).name if rows else ds[0].name
    best = next((d for d in ds if d.name == best_name), ds[0])
    for i, d in enumerate(ds):
        if d is best:
            continue
        try:
            r = winner_map(d, best)
            paths = save(winner_figure(d, best, result=r), f"winner-{i}")
        except LterrorError as exc:
            ctx["missing"].append({"name": d.name, "what": f"winner map against {best.name}", "why": str(exc)})
            continue
        ctx["winners"].append({"name": d.name, "best": best.name, "share_a": f"{r.share_a:.1%}",
                               "share_b": f"{r.share_b:.1%}", "disagree": r.means_disagree,
                               "figure": figure(paths[0], f"winner map of {d.name} against {best.name}", paths[1:])})
    with_bias = [d for d in ds if str(d.reference) != "mean" and getattr(d, "bias_image", None) is not None]
    if with_bias:
        ctx["bias"] = figure(save(bias_figure(with_bias), "bias")[0], "bias maps")
    if all(getattr(d, "spectrum_2d", None) is not None for d in ds):
        paths = save(spectrum_2d_figure(ds), "spectrum-2d")
        ctx["spectrum"] = figure(paths[0], "2D error spectra", paths[1:])
        for d in ds:
            for b in d.anisotropy or []:
                ctx["anisotropy"].append({"name": d.name, "band": f"{b['band'][0]:g}-{b['band'][1]:g}",
                                          "axes": _fmt(b.get("axes_over_diagonals")), "xy": _fmt(b.get("x_over_y"))})
    if all(getattr(d, "tile_ese", None) is not None for d in ds):
        ctx["local"] = figure(save(local_ese_figure(ds), "local-ese")[0], "local ESE")
    return ctx


def _fmt(x) -> str | None:
    return None if x is None else f"{x:.3g}"
