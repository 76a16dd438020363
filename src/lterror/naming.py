"""Turning labels into file names.

Study, scene and algorithm names are free-form labels ("PT (ld, 16 spp)"); wherever they become
part of a path they go through :func:`slugify`, the one place that decides how.
"""

from __future__ import annotations

import hashlib
import re
import unicodedata

__all__ = ["pair_path", "slugify"]

_UNSAFE = re.compile(r"[^a-z0-9._-]+")
_RESERVED = {"con", "prn", "aux", "nul", *(f"com{i}" for i in range(10)), *(f"lpt{i}" for i in range(10))}


def slugify(name: str) -> str:
    """A safe, stable, non-empty file name for a label.

    Accents are stripped (NFKD), letters lower-cased, every run of characters other than
    ``a-z 0-9 . _ -`` becomes one ``-``, and leading/trailing ``-``/``.`` are dropped, so the result
    never starts with ``.`` (lterror's temporary files do) and is never ``.`` or ``..``. A label with
    nothing left (``"???"``, ``"光"``) becomes ``x-<8 hex digits of its SHA-1>``, stable across runs and
    machines. Names reserved on Windows get a trailing ``_``. At most 80 characters (longer ones keep
    72 and add a hash, so distinct long labels stay distinct).

    Parameters
    ----------
    name : str
        Any label.

    Returns
    -------
    str
        For example ``slugify("PT (ld, 16 spp)") == "pt-ld-16-spp"``.
    """
    text = unicodedata.normalize("NFKD", str(name)).encode("ascii", "ignore").decode("ascii")
    slug = _UNSAFE.sub("-", text.lower()).strip("-.")
    digest = hashlib.sha1(str(name).encode("utf-8")).hexdigest()[:8]
    if not slug:
        return f"x-{digest}"
    if len(slug) > 80:
        slug = f"{slug[:72].rstrip('-.')}-{digest[:7]}"
    if slug.split(".")[0] in _RESERVED:
        slug += "_"
    return slug


def pair_path(scene: str, algorithm: str) -> str:
    """The relative path ``<scene slug>/<algorithm slug>`` of a (scene, algorithm) pair.

    The one rule for everything lterror stores per pair: its runs (``runs/<pair_path>/``) and its
    descriptor (``descriptors/<pair_path>.json``). A study refuses two scenes or two algorithms
    with the same slug, so distinct pairs get distinct paths; a flat ``<scene>--<algorithm>`` name
    would not be (scene ``a`` with algorithm ``b--c`` and scene ``a--b`` with ``c`` meet), since
    slugs may contain ``-`` but never ``/``.
    """
    return f"{slugify(scene)}/{slugify(algorithm)}"
