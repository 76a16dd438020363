"""Turning labels into file names.

Study, scene and algorithm names are free-form labels ("PT (ld, 16 spp)"); wherever they become
part of a path they go through :func:`slugify`, the one place that decides how.
"""

from __future__ import annotations

import hashlib
import re
import unicodedata

__all__ = ["algorithm_stem", "pair_path", "rung_label", "rung_of", "slugify"]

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


#: a ladder rung's label: ``"<algorithm> @<multiple>x"`` (lterror.study refuses an algorithm so named)
_RUNG = re.compile(r"^(?P<base>.+) @(?P<multiple>[1-9][0-9]*)x$", re.DOTALL)


def rung_label(algorithm: str, multiple: int) -> str:
    """The label of rung ``multiple`` of ``algorithm``'s budget ladder, e.g. ``"pt @4x"``.

    Rung 1 is the algorithm itself (its own label); the others are labels of this form, which
    :func:`lterror.study.parse_study` refuses as an ``[[algorithm]]`` name.
    """
    return algorithm if int(multiple) == 1 else f"{algorithm} @{int(multiple)}x"


def rung_of(label: str) -> tuple[str, int] | None:
    """``(algorithm, multiple)`` of a rung's label (:func:`rung_label`), or None for any other."""
    m = _RUNG.match(str(label))
    return None if m is None else (m["base"], int(m["multiple"]))


def algorithm_stem(label: str) -> str:
    """The file-name stem of an algorithm's label: its :func:`slugify`, or for a ladder rung
    ``"<slug of the algorithm>@<multiple>x"``.

    ``@`` is never part of a slug, so a rung's stem meets no algorithm's: rung 2 of ``"pt"``
    (``pt@2x``) and an algorithm named ``"pt 2x"`` (``pt-2x``) get distinct folders and files.
    """
    rung = rung_of(label)
    return slugify(label) if rung is None else f"{slugify(rung[0])}@{rung[1]}x"


def pair_path(scene: str, algorithm: str) -> str:
    """The relative path ``<scene slug>/<algorithm slug>`` of a (scene, algorithm) pair.

    The one rule for everything lterror stores per pair: its runs (``runs/<pair_path>/``) and its
    descriptor (``descriptors/<pair_path>.json``). A study refuses two scenes or two algorithms
    with the same slug, so distinct pairs get distinct paths; a flat ``<scene>--<algorithm>`` name
    would not be (scene ``a`` with algorithm ``b--c`` and scene ``a--b`` with ``c`` meet), since
    slugs may contain ``-`` but never ``/``. A ladder rung's algorithm part is its
    :func:`algorithm_stem` (``pt@2x``).
    """
    return f"{slugify(scene)}/{algorithm_stem(algorithm)}"
