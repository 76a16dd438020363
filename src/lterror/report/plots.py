"""The error spectrum ensemble (ESE) plot, in the style of Celarek et al. (2019), figure 1.

For each algorithm: the ensemble mean of the radially averaged error power spectra as a line, and
three nested translucent bands in the same colour between the percentile-group curves of METHOD.md
section 3.11: tail (G1 to G6), body (G2 to G5) and head (G3 to G4). The error power is on a log
scale over linear frequency in cycles per pixel. Runs are time normalised, so the curves of
algorithms with different budgets are comparable at equal time.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from lterror.errors import InputError
from lterror.region import Region
from lterror.report._style import colour_for, figure_format, plain, plt, save_figure, style

# (first group, last group, alpha): 0-based rows of ese_bands; nested, so overlaps darken inwards
BANDS = (("tail", 0, 5, 0.13), ("body", 1, 4, 0.17), ("head", 2, 3, 0.22))


def region_size(desc) -> tuple[int, int]:
    """(height, width) of a descriptor's analysis region (:class:`lterror.region.Region`)."""
    return Region.of_descriptor(desc).size


def check_same_region(descriptors: Sequence) -> None:
    """Refuse descriptors whose spectra are not comparable in one plot.

    Raises
    ------
    InputError
        The descriptors have different analysis region sizes (or frequency bins): unnormalised
        power spectra of different sizes differ by the pixel count, and their bins differ.
    """
    sizes = [(region_size(d), len(np.asarray(d.frequency))) for d in descriptors]
    if len(set(sizes)) > 1:
        listing = ", ".join(f"{d.name} ({h}x{w} region, {b} bins)"
                            for d, ((h, w), b) in zip(descriptors, sizes))
        raise InputError(
            f"cannot plot descriptors of different analysis region sizes in one ESE plot: {listing}; "
            "their unnormalised spectra are not comparable. Plot them separately, or analyse the "
            "runs with the same resolution and region")


def check_ci(descriptors: Sequence) -> None:
    """Refuse ``ci=True`` for a descriptor without ``ese_mean_ci95`` (written before lterror computed
    it, or of an unfitting shape).

    Raises
    ------
    InputError
        Naming the descriptor and the remedy.
    """
    for d in descriptors:
        ci = getattr(d, "ese_mean_ci95", None)
        if ci is None:
            raise InputError(f"{d.name!r}: the descriptor has no ese_mean_ci95 (the interval of the ESE mean, "
                             "which descriptors written by an earlier lterror lack); re-run `lterror analyze` "
                             "to compute it, or plot without --ci")
        if np.shape(ci) != (2, np.size(d.frequency)):
            raise InputError(f"{d.name!r}: ese_mean_ci95 has shape {np.shape(ci)}, not (2, "
                             f"{np.size(d.frequency)}) for its frequency bins; re-run `lterror analyze`")


def _n_text(descriptors: Sequence) -> str:
    ns = [int(d.n) for d in descriptors]
    if len(set(ns)) == 1:
        return f"N = {ns[0]} runs" + (" each" if len(ns) > 1 else "")
    return "N = " + ", ".join(f"{n} ({plain(d.name)})" for d, n in zip(descriptors, ns))


def ese_figure(descriptors: Sequence, *, colors: Mapping[str, str] | None = None,
               title: str | None = None, ci: bool = False, bands: bool = True, width: float = 5.0,
               height: float = 3.4):
    """Draw the ESE plot of one or more descriptors on shared axes.

    Parameters
    ----------
    descriptors : sequence of Descriptor
        One per algorithm, all with the same analysis region size.
    colors : mapping, optional
        Colour per descriptor ``name`` (see :func:`lterror.report.palette`); others get palette
        colours in order.
    title : str, optional
        Axes title.
    ci : bool, optional
        Also draw each descriptor's ``ese_mean_ci95`` (the 95 % bootstrap-t interval of the ensemble
        mean per frequency) as a thin band around its mean line, gid ``ese-ci-i``.
    bands : bool, optional
        Draw the percentile bands (False with ``ci``: the mean curves and their intervals alone,
        which stay readable where the interval is as wide as a band).
    width, height : float, optional
        Figure size in inches (5 x 3.4 fits one column of a two-column paper at 0.7 scale).

    Returns
    -------
    matplotlib.figure.Figure
        The mean line of descriptor ``i`` has gid ``ese-mean-i``, its legend text ``legend-label-i``
        and the axes background ``ese-axes`` (for tests and for editing the SVG).

    Raises
    ------
    InputError
        No descriptors, different region sizes (:func:`check_same_region`), descriptors that are not
        comparable (:func:`lterror.descriptor.check_comparable`: error kind, reference mode, channel
        or region), or ``ci`` for a descriptor without ``ese_mean_ci95`` (:func:`check_ci`).
    """
    from lterror.descriptor import check_comparable

    descriptors = list(descriptors)
    if not descriptors:
        raise InputError("no descriptors to plot: give at least one NAME.json / NAME.npz")
    check_same_region(descriptors)
    check_comparable(descriptors)
    if ci:
        check_ci(descriptors)
    with style():
        fig, ax = plt.subplots(figsize=(width, height), layout="constrained")
        handles = []
        for i, d in enumerate(descriptors):
            color = colour_for(d.name, colors, i)
            freq = np.asarray(d.frequency, dtype=float)
            group_curves = np.asarray(d.ese_bands, dtype=float)
            for kind, lo, hi, alpha in BANDS if bands else ():
                a, b = group_curves[lo], group_curves[hi]
                if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
                    continue  # empty percentile group (N < 10): no band rather than a wrong one
                ax.fill_between(freq, np.minimum(a, b), np.maximum(a, b), color=color, alpha=alpha,
                                linewidth=0, gid=f"ese-{kind}-{i}")
            if ci:
                low, high = np.asarray(d.ese_mean_ci95, dtype=float)
                # above the percentile bands, below the line; a band that wide would hide nothing
                ax.fill_between(freq, low, high, color=color, alpha=0.45 if bands else 0.3, linewidth=0,
                                zorder=1.5, gid=f"ese-ci-{i}")
            (line,) = ax.plot(freq, np.asarray(d.ese_mean, dtype=float), color=color, linewidth=1.4,
                              label=plain(d.label), gid=f"ese-mean-{i}")
            handles.append(line)
        ax.set_yscale("log")
        ax.patch.set_gid("ese-axes")  # the axes frame in the SVG: maps the data to file coordinates
        ax.set_xlim(float(min(np.min(d.frequency) for d in descriptors)),
                    float(max(np.max(d.frequency) for d in descriptors)))
        ax.set_xlabel("frequency (cycles per pixel)")
        ax.set_ylabel("error power (time-normalised)")
        ax.grid(True, which="major", color="0.9", linewidth=0.6)
        ax.set_axisbelow(True)
        if title:
            fig.suptitle(plain(title))  # above the legend, which sits above the axes
        if bands:
            what = (f"{_n_text(descriptors)}; bands between the group means of the runs ranked by MSE:\n"
                    "tail 0-10 to 90-100 %, body 10-20 to 80-90 %, head 20-50 to 50-80 %"
                    + ("\nshaded around each line: 95 % interval of the ensemble mean" if ci else ""))
        else:
            what = (f"{_n_text(descriptors)}; line: the ensemble mean (all runs)"
                    + (";\nshaded: its 95 % interval (bootstrap-t over the runs, per frequency)" if ci else ""))
        legend = ax.legend(handles=handles, loc="lower left", bbox_to_anchor=(0.0, 1.01),
                           frameon=False, borderaxespad=0.0, handlelength=1.6, title=what, alignment="left")
        legend.get_title().set_fontsize(7.5)
        legend.get_title().set_gid("legend-title")
        for i, text in enumerate(legend.get_texts()):
            text.set_gid(f"legend-label-{i}")
    return fig


def plot_ese(descriptors: Sequence, *, out: str | os.PathLike, colors: Mapping[str, str] | None = None,
             title: str | None = None, ci: bool = False) -> Path:
    """Write the ESE plot of ``descriptors`` to ``out`` (.svg, .pdf or .png); return its path.

    See :func:`ese_figure` for the parameters (``ci=True`` draws the interval of each mean curve).
    """
    figure_format(out)  # refuse a bad suffix before drawing
    return save_figure(ese_figure(descriptors, colors=colors, title=title, ci=ci), out)
