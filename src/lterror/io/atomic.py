"""Atomic output: write to a temporary name in the same folder, then rename over the target.

A reader (or a resumed study) therefore sees either the complete old file, the complete new file,
or nothing; never a truncated one. Temporary names are ``.<name>.<pid>-<8 hex>.partial``: they
start with ``.`` and end with ``.partial``, so that they never match ``*.exr`` or ``*.json`` globs,
and :func:`sweep_partials` removes only names of exactly this form. The temporary file is created
(``O_CREAT | O_EXCL | O_NOFOLLOW``) before the writer gets its name, so a writer never writes
through a symbolic link or into a file that existed.
"""

from __future__ import annotations

import contextlib
import os
import re
import stat
import uuid
from pathlib import Path
from typing import Iterator

TEMP_SUFFIX = ".partial"
#: the temporary names lterror makes (temp_name_for); the writer's pid is group 1
_TEMP_NAME = re.compile(r"\..+\.(\d+)-[0-9a-f]{8}" + re.escape(TEMP_SUFFIX))
_CREATE = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)


#: the temporary files this process is writing now: a process stopped by a signal mid-write
#: (a worker whose parent died) removes them before it exits (remove_open_partials)
_OPEN: set[Path] = set()


def remove_open_partials() -> None:
    """Remove the temporary files this process is writing (for a process about to ``os._exit``,
    which skips the ``finally`` that would): a resumed study then finds no partial file whose
    writer died after its sweep."""
    for tmp in list(_OPEN):
        with contextlib.suppress(OSError):
            tmp.unlink()


def temp_name_for(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}{TEMP_SUFFIX}")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a new, empty temporary file next to ``path``; on success fsync it and rename it to
    ``path``.

    On an exception the temporary file is removed and ``path`` is left untouched.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_name_for(target)
    _OPEN.add(tmp)
    try:
        os.close(os.open(tmp, _CREATE, 0o666))
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
    finally:
        _OPEN.discard(tmp)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def refuse_foreign_file(path: str | os.PathLike, *, ours: bool, what: str) -> None:
    """Refuse (:class:`~lterror.errors.InputError`) to replace ``path`` unless it is absent or
    ``ours`` (the caller found lterror's mark in it): a file lterror did not write is never
    overwritten. ``what`` names the kind, e.g. "a figure"."""
    from lterror.errors import InputError

    path = Path(path)
    if path.exists() and (path.is_dir() or not ours):
        raise InputError(f"{path}: exists and is not {what} lterror wrote; it is not overwritten. Choose "
                         "another --out or move the file away")


def pid_alive(pid: int) -> bool:
    """Whether a process with this pid exists (the owner of a temporary name)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def sweep_partials(folder: str | os.PathLike) -> list[Path]:
    """Remove leftover temporary files of interrupted writes below ``folder``; return them.

    Only regular files named exactly as :func:`temp_name_for` names them, whose writing process
    is gone, are removed; symbolic links are neither followed (a linked folder is not entered,
    nor is ``folder`` itself if it is a link) nor removed.
    """
    top = Path(folder)
    if top.is_symlink() or not top.is_dir():
        return []
    removed = []
    for dirpath, _dirs, files in os.walk(top):  # followlinks=False
        for name in files:
            m = _TEMP_NAME.fullmatch(name)
            if m is None or pid_alive(int(m.group(1))):
                continue
            p = Path(dirpath) / name
            try:
                if not stat.S_ISREG(os.lstat(p).st_mode):
                    continue
                p.unlink()
            except FileNotFoundError:
                continue
            removed.append(p)
    return removed
