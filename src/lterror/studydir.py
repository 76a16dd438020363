"""The study directory: one object owns its layout.

::

    DIR/manifest.sqlite                         lterror.manifest
    DIR/runs/<scene>/<algorithm>/<idx>_seed<seed>.exr
    DIR/references/<scene>/...                  runs of references lterror renders, and their mean
    DIR/descriptors/<scene>/<algorithm>.{npz,json}
    DIR/report/index.html                       and figures/, with the report's record

``<scene>/<algorithm>`` is :func:`lterror.naming.pair_path`. The runner, the analysis, the report
and the command line ask a :class:`StudyDir` for these paths instead of spelling them out.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from lterror.naming import pair_path

__all__ = ["StudyDir"]


@dataclass(frozen=True)
class StudyDir:
    """A study directory made (or being made) by ``lterror generate``."""

    root: Path

    MANIFEST = "manifest.sqlite"
    RUNS = "runs"
    REFERENCES = "references"
    DESCRIPTORS = "descriptors"
    REPORT = "report"

    def __init__(self, root: str | os.PathLike):
        object.__setattr__(self, "root", Path(root))

    @classmethod
    def containing(cls, path: str | os.PathLike) -> "StudyDir | None":
        """The study whose manifest is in ``path`` or the nearest of its parents, or None (this is how
        ``lterror analyze DIR/runs/<scene>/<algorithm>`` finds the study's spp and seconds)."""
        p = Path(path).resolve()
        if p.is_file():
            p = p.parent
        for d in (p, *p.parents):
            if (d / cls.MANIFEST).is_file():
                return cls(d)
        return None

    @property
    def manifest_path(self) -> Path:
        return self.root / self.MANIFEST

    @property
    def runs(self) -> Path:
        return self.root / self.RUNS

    @property
    def references(self) -> Path:
        return self.root / self.REFERENCES

    @property
    def descriptors(self) -> Path:
        return self.root / self.DESCRIPTORS

    @property
    def report(self) -> Path:
        return self.root / self.REPORT

    def is_study(self) -> bool:
        """A manifest and a runs folder: what ``lterror analyze DIR`` treats as a whole study."""
        return self.manifest_path.is_file() and self.runs.is_dir()

    @classmethod
    def relative_run_folder(cls, scene: str, algorithm: str) -> str:
        """A pair's run folder relative to the study (POSIX form, as the manifest stores it)."""
        return f"{cls.RUNS}/{pair_path(scene, algorithm)}"

    def run_folder(self, scene: str, algorithm: str) -> Path:
        return self.root / self.relative_run_folder(scene, algorithm)
