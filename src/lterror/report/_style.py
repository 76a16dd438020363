"""Shared figure style: colour-blind-safe palette, matplotlib settings, atomic saving by suffix.

The palette is Okabe and Ito's (2008) eight colours, ordered so that the first ones stay
distinguishable for the common colour-vision deficiencies and in greyscale print; yellow, which
is nearly invisible on white, comes last.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Iterable, Iterator, Mapping

import matplotlib

matplotlib.use("Agg")  # headless: no display is needed (or wanted) to write figures

import matplotlib.pyplot as plt  # noqa: E402

from lterror.errors import InputError  # noqa: E402
from lterror.io.atomic import atomic_path, refuse_foreign_file  # noqa: E402

OKABE_ITO = (
    "#0072B2",  # blue
    "#D55E00",  # vermillion
    "#009E73",  # bluish green
    "#CC79A7",  # reddish purple
    "#E69F00",  # orange
    "#56B4E9",  # sky blue
    "#000000",  # black
    "#F0E442",  # yellow
)

FIGURE_SUFFIXES = {".svg": "svg", ".pdf": "pdf", ".png": "png"}

# Text stays text in SVG (editable in a paper's figure), fonts are embedded as TrueType in PDF,
# and paths are not simplified so that a plotted curve keeps every data point.
RC = {
    "svg.fonttype": "none",
    "pdf.fonttype": 42,
    "path.simplify": False,
    "font.size": 9,
    "axes.titlesize": 9,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "savefig.dpi": 200,
    "savefig.bbox": "tight",
    "image.interpolation": "nearest",
}


def palette(names: Iterable[str]) -> dict[str, str]:
    """Assign each algorithm name a fixed colour, in order of first appearance.

    Build it once per report from every algorithm of every scene and pass it to each figure, so that
    an algorithm has the same colour throughout. More than eight names cycle through the palette.
    """
    out: dict[str, str] = {}
    for name in names:
        if name not in out:
            out[name] = OKABE_ITO[len(out) % len(OKABE_ITO)]
    return out


def colour_for(name: str, colors: Mapping[str, str] | None, index: int) -> str:
    """``colors[name]`` if given, else the palette colour of position ``index``."""
    if colors and name in colors:
        return colors[name]
    return OKABE_ITO[index % len(OKABE_ITO)]


@contextlib.contextmanager
def style() -> Iterator[None]:
    """Context in which figures are drawn and saved with :data:`RC`."""
    with plt.rc_context(RC):
        yield


def figure_format(out: str | os.PathLike) -> str:
    """matplotlib format name for the suffix of ``out``; InputError for anything but .svg/.pdf/.png."""
    suffix = Path(out).suffix.lower()
    if suffix not in FIGURE_SUFFIXES:
        raise InputError(f"{out}: unsupported figure format {suffix or '(no suffix)'}; "
                         "name the output .svg, .pdf or .png")
    return FIGURE_SUFFIXES[suffix]


#: what every figure lterror writes carries in its metadata (PNG Software, SVG and PDF Creator)
FIGURE_MARK = "lterror figure"


def _is_our_figure(path: Path) -> bool:
    try:
        return FIGURE_MARK.encode() in path.read_bytes()
    except OSError:
        return False


def save_figure(fig, out: str | os.PathLike, *, close: bool = True, owned: bool = False) -> Path:
    """Write ``fig`` to ``out`` (format from the suffix) atomically, close it, return the path.

    A file already at ``out`` is replaced only if it is a figure lterror wrote (its metadata holds
    :data:`FIGURE_MARK`), or with ``owned`` (a report, whose folder's record says what it wrote)."""
    fmt = figure_format(out)
    target = Path(out)
    try:
        if not owned:
            refuse_foreign_file(target, ours=target.is_file() and _is_our_figure(target), what="a figure")
        with style(), atomic_path(target) as tmp:
            # metadata without a date keeps SVG/PDF output reproducible byte for byte
            meta = {"svg": {"Date": None, "Creator": FIGURE_MARK}, "pdf": {"CreationDate": None, "Creator": FIGURE_MARK},
                    "png": {"Software": FIGURE_MARK}}.get(fmt, {})
            fig.savefig(tmp, format=fmt, metadata=meta)
    finally:
        if close:
            plt.close(fig)
    return target


def save_formats(fig, base: str | os.PathLike, suffixes: Iterable[str]) -> list[Path]:
    """Write ``fig`` as ``base`` + each suffix (e.g. ``(".svg", ".pdf", ".png")``), then close it.

    The layout is computed by the first save and kept for the others (each would otherwise run
    the constrained layout again: a third of a report's time)."""
    try:
        paths = []
        for s in suffixes:
            paths.append(save_figure(fig, f"{base}{s}", close=False, owned=True))
            fig.set_layout_engine("none")
        return paths
    finally:
        plt.close(fig)


def plain(text: str) -> str:
    """``text`` shown literally by matplotlib (a ``$`` would otherwise start mathtext)."""
    return str(text).replace("$", r"\$")
