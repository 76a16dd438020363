"""Reading a descriptor's runs back: paths, the analysis plane of the region, the error images."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from lterror.ensemble import ErrorContext, plane
from lterror.errors import InputError
from lterror.io.images import read_image
from lterror.region import Region


def run_path(desc, index: int) -> Path:
    """Path of run ``index`` of ``desc``, relative paths tried against the cwd and ``desc.source``."""
    runs = getattr(desc, "runs", None) or []
    if not 0 <= index < len(runs):
        raise InputError(f"descriptor {desc.name!r} lists {len(runs)} runs; run {index} is not among them "
                         "(re-analyse the runs to record their paths)")
    p = Path(runs[index]["path"])
    if p.is_absolute() or p.exists() or not getattr(desc, "source", None):
        return p
    alt = Path(desc.source) / p
    return alt if alt.exists() else p


def region_slice(desc, shape: tuple[int, ...]) -> tuple[slice, slice]:
    """(rows, columns) of a descriptor's region (:class:`lterror.region.Region`) in an image of ``shape``."""
    region = Region.of_descriptor(desc)
    if not getattr(desc, "region", None):  # a descriptor written without its region: the whole frame
        return slice(0, shape[0]), slice(0, shape[1])
    return region.rows, region.cols


def region_plane(desc, image: np.ndarray, *, what: str = "image") -> np.ndarray:
    """The float64 analysis plane (luminance or the descriptor's channel) of the region of ``image``."""
    img = np.asarray(image)
    expected = np.asarray(desc.mean_image).shape[:2]
    if img.shape[:2] != expected:
        raise InputError(f"{what}: size {img.shape[1]}x{img.shape[0]} differs from the analysed runs' "
                         f"{expected[1]}x{expected[0]}; use the images the descriptor was computed from")
    rows, cols = region_slice(desc, img.shape)
    return plane(img[rows, cols], getattr(desc, "channel", "Y") or "Y")


def reference_plane(desc, reference: str | os.PathLike | None = None) -> np.ndarray:
    """Y_ref of the region: the given reference, else the descriptor's own, else the mean image."""
    ref = reference if reference is not None else getattr(desc, "reference", "mean")
    if ref is None or str(ref) == "mean":
        return region_plane(desc, desc.mean_image, what="mean image")
    return region_plane(desc, read_image(ref), what=str(ref))


def run_plane(desc, index: int, *, needed_for: str) -> np.ndarray:
    """The region plane of run ``index``; a missing file names the run and what needs it."""
    path = run_path(desc, index)
    if not path.is_file():
        raise InputError(f"{path}: run {index} of {desc.name!r} not found; {needed_for} needs the run files "
                         "the descriptor was computed from")
    return region_plane(desc, read_image(path), what=str(path))


def error_image(desc, index: int, y_ref: np.ndarray) -> np.ndarray:
    """E_n of METHOD.md 3.4 for run ``index``: time normalised, relative where the descriptor is."""
    y = run_plane(desc, index, needed_for="the error image of a single run")
    ctx = ErrorContext(reference=y_ref, relative=getattr(desc, "error", "absolute") == "relative")
    return ctx.error(y, float(desc.runs[index]["spp"])) * np.sqrt(float(desc.time_per_sample))
