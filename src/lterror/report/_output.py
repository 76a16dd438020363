"""The report folder: what a report may write there, and what it may remove.

A report writes ``index.html`` and ``figures/...`` and keeps a record of them, :data:`RECORD_NAME`
(JSON: the files it wrote and the folders it created, relative to the report folder), written
atomically after everything else. A later report removes only recorded files that it no longer
writes, and recorded folders left empty; it never deletes a file it did not write, and it
overwrites one only with ``force``. Before the first figure, the record is rewritten with the files
about to be written, so an interrupted report leaves nothing unrecorded behind.

A non-empty folder without a record is refused (``force`` writes into it anyway, at the report's
own names only), except the default ``SOURCE/report`` holding exactly what an earlier lterror
version wrote there (an lterror ``index.html`` and figures named as the report names them): it is
written into, but nothing in it is deleted, since nothing in it is recorded.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path, PurePosixPath
from typing import Iterable

from lterror.errors import InputError, warn
from lterror.io.atomic import TEMP_SUFFIX, atomic_write_text

RECORD_NAME = ".lterror-report.json"
_RECORD_FORMAT = "lterror-report"
_LIST_AT_MOST = 3

# what reports before the record wrote into SOURCE/report (figures/NN-scene[/channel]/name.ext)
_LEGACY_FIGURE = re.compile(r"figures/\d{2}-[a-z0-9._-]+/(?:[RGB]/)?"
                            r"(?:ese|sdpp|covariance|mean|(?:mse-vs-n|runs)-\d{2}-[a-z0-9._-]+)\.(?:svg|pdf|png)")
_LEGACY_PAGE_MARKS = ("by lterror", "Quantifying the Error of Light Transport Algorithms")


def _listing(out: Path, rels: Iterable[str]) -> str:
    rels = sorted(rels)
    shown = ", ".join(str(out / r) for r in rels[:_LIST_AT_MOST])
    return shown + (", ..." if len(rels) > _LIST_AT_MOST else "")


def _contents(out: Path) -> tuple[set[str], set[str]]:
    """(files, folders) below ``out`` as relative POSIX paths, without the record and without
    lterror's own temporary files of interrupted writes (``.NAME.<pid>-<hex>.partial``)."""
    files, folders = set(), set()
    for root, dirs, names in os.walk(out):
        rel_root = Path(root).relative_to(out)
        folders.update((rel_root / d).as_posix() for d in dirs)
        files.update((rel_root / n).as_posix() for n in names
                     if not (n.startswith(".") and n.endswith(TEMP_SUFFIX)))
    files.discard(RECORD_NAME)
    return files, folders


def _is_inside(rel) -> bool:
    """A record entry names a path inside the report folder (a hand-edited record must not make
    the report delete anything elsewhere)."""
    p = PurePosixPath(rel) if isinstance(rel, str) else None
    return p is not None and not p.is_absolute() and ".." not in p.parts and p.parts != ()


def _no_link_between(out: Path, rel: str) -> bool:
    """No symbolic link from ``out`` down to ``out/rel``: what is removed is the report's own file,
    not one a link leads to."""
    p = out
    for part in PurePosixPath(rel).parts:
        p = p / part
        if p.is_symlink():
            return False
    return True


def _read_record(out: Path) -> dict | None:
    path = out / RECORD_NAME
    if not path.is_file():
        return None
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
        if not (isinstance(rec, dict) and rec.get("format") == _RECORD_FORMAT
                and all(_is_inside(x) for x in rec.get("files", []) + rec.get("folders", []))):
            raise ValueError("not an lterror report record")
    except (OSError, ValueError, TypeError) as exc:
        warn(f"{path}: unreadable report record ({exc}); nothing in {out} is taken as the report's own")
        return None
    return rec


def _is_legacy_report(out: Path, files: set[str]) -> bool:
    """Only an lterror index.html and figures named as an lterror report names them."""
    if "index.html" not in files or not all(f == "index.html" or _LEGACY_FIGURE.fullmatch(f) for f in files):
        return False
    try:
        with open(out / "index.html", encoding="utf-8", errors="replace") as fh:
            head = fh.read(65536)
    except OSError:
        return False
    return all(mark in head for mark in _LEGACY_PAGE_MARKS)


class ReportFolder:
    """The report folder of one report: checked when made, then told what was written.

    Parameters
    ----------
    path : path-like
        The report folder (``--out``).
    planned : iterable of str
        Every file the report may write, relative POSIX paths.
    force : bool
        Write into a folder holding files lterror did not write (overwriting only files at the
        planned names; deleting nothing that is not recorded).
    default : bool
        ``path`` is the default ``SOURCE/report``: a report of an earlier lterror version there
        (no record) is accepted.

    Raises
    ------
    InputError
        ``path`` is a file or cannot be created or written, holds files lterror did not write
        (without ``force``), or a planned file's place is taken by a folder or a folder's by a file.
    """

    def __init__(self, path: str | os.PathLike, planned: Iterable[str], *, force: bool = False,
                 default: bool = False):
        self.path = out = Path(path)
        self.written: set[str] = set()
        planned = set(planned)
        if out.exists() and not out.is_dir():
            raise InputError(f"{out}: a file, not a folder; give a folder for --out (the report writes "
                             "index.html and figures/ into it)")
        files, folders = _contents(out) if out.is_dir() else (set(), set())
        record = _read_record(out) if out.is_dir() else None
        if record is not None:
            mine, my_folders = set(record.get("files", [])), set(record.get("folders", []))
            overwritable = mine
        else:
            mine, my_folders = set(), set()  # nothing recorded: nothing may be deleted
            legacy = bool(files) and default and _is_legacy_report(out, files)
            if files and not (force or legacy):
                raise InputError(f"{out}: this folder holds files lterror did not write "
                                 f"({_listing(out, files)}); choose an empty or new --out folder, or pass "
                                 "--force to write the report into it (nothing of yours is deleted)")
            overwritable = files if legacy else set()
        taken = {f for f in planned & files if f not in overwritable}
        if taken and not force:
            raise InputError(f"{out}: files lterror did not write are where the report writes its own "
                             f"({_listing(out, taken)}); move them, choose another --out folder, or pass "
                             "--force to overwrite them")
        self._check_places(planned)
        # folders the report will create: recorded, so that a later report can remove them once empty
        new_folders = {p.as_posix() for f in planned for p in Path(f).parents
                       if p != Path(".") and p.as_posix() not in folders}
        self._mine = mine | (planned - taken)
        self._folders = (my_folders & folders) | new_folders
        try:
            out.mkdir(parents=True, exist_ok=True)
            self._write_record(self._mine)  # before any figure: an interrupted report leaves all recorded
        except OSError as exc:
            raise InputError(f"{out}: cannot write the report there ({exc.strerror or exc}); choose a "
                             "writable --out folder") from None

    def _check_places(self, planned: set[str]) -> None:
        """A planned file must be a file (or nothing) and its folders folders: nothing of the user's
        is replaced by a folder, not even with force, and no symbolic link leads the report elsewhere."""
        seen: set[Path] = set()
        for rel in sorted(planned):
            target = self.path / rel
            for p in [*reversed(Path(rel).parents[:-1]), Path(rel)]:
                q = self.path / p
                if q in seen:
                    continue
                seen.add(q)
                if q == target:
                    bad = q.is_symlink() or (q.exists() and not q.is_file())
                    what = "a folder or link where the report writes a file"
                else:
                    bad = q.is_symlink() or (q.exists() and not q.is_dir())
                    what = f"a file or link where the report needs a folder (for {rel})"
                if bad:
                    raise InputError(f"{q}: {what}; move it away or choose another --out folder")

    def wrote(self, paths: Iterable[Path]) -> None:
        self.written.update(Path(p).relative_to(self.path).as_posix() for p in paths)

    def finish(self) -> list[Path]:
        """Remove recorded files this report did not write and recorded folders left empty, then
        write the record of what it wrote; return what was removed."""
        removed = []
        for rel in sorted(self._mine - self.written):
            p = self.path / rel
            if _no_link_between(self.path, rel) and p.is_file():
                p.unlink()
                removed.append(p)
        for rel in sorted(self._folders, key=lambda r: r.count("/"), reverse=True):
            p = self.path / rel
            if _no_link_between(self.path, rel) and p.is_dir() and not any(p.iterdir()):
                p.rmdir()
                removed.append(p)
        self._folders = {f for f in self._folders if (self.path / f).is_dir()}
        self._write_record(self.written)
        return removed

    def _write_record(self, files: set[str]) -> None:
        from lterror import __version__

        atomic_write_text(self.path / RECORD_NAME, json.dumps(
            {"format": _RECORD_FORMAT, "version": 1, "written_by": f"lterror {__version__}",
             "files": sorted(files), "folders": sorted(self._folders)}, indent=1) + "\n")
