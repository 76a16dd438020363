"""What ``generate`` checks of a study folder before it writes into it, and of a done run's file.

Workers write each EXR to a temporary name (``.<name>.<pid>-<hex>.partial``) and rename it; the
parent marks the row ``done`` only after the file exists, and records its size. On resume, leftover
temporary files are swept, every ``done`` run is checked (its file exists, has the recorded size
and a sound OpenEXR header and line-offset table; with ``verify`` it is decoded in full), a missing
or damaged one is rendered again with its own seed, and only unfinished indices are rendered, each
with its own seed. A failed render is recorded as ``failed`` with its error and
retried with the *same* seed up to ``retries`` times (a new seed would silently drop exactly the
bad runs the method exists to show); remaining failures are reported at the end while the other
runs go on, and a later ``generate`` tries them again. A changed study file is refused on resume,
except a larger ``runs``. One ``generate`` at a time per DIR (a lock file, never followed if it is
a symbolic link). A ``runs/`` folder or a pair folder that is a symbolic link is refused: lterror
writes and sweeps only inside DIR. A full disk stops the study with a
:class:`~lterror.errors.StudyError` (the runs done so far are kept; run it again with more space).
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
from pathlib import Path
from typing import Iterator

from lterror.errors import StudyError

LOCK_NAME = ".lterror.lock"


def _remedy(exc: OSError) -> str:
    """What to do about a failed write in the study folder."""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return "free disk space and run `lterror generate` again (the runs done so far are kept)"
    if exc.errno == errno.EROFS:
        return "the file system is read-only: choose a writable --out folder"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return "no permission to write there: choose another --out folder"
    return "choose another --out folder"


@contextlib.contextmanager
def _lock(out: Path) -> Iterator[None]:
    import fcntl

    path = out / LOCK_NAME
    try:
        out.mkdir(parents=True, exist_ok=True)
        # never through a link: the file persists, and its content is overwritten with our pid
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise StudyError(f"{path} is a symbolic link, not lterror's lock file; lterror does not write "
                             "through it (that would overwrite the file it points to); choose another --out "
                             "folder") from None
        raise StudyError(f"{exc.filename or path}: cannot create the study's lock file ({exc.strerror}); "
                         f"{_remedy(exc)}") from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise StudyError(f"{path} is not a regular file, so not lterror's lock file; choose another --out folder")
    with open(fd, "r+") as fh:  # closing releases the lock (so does any death of the process)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = fh.read().strip() or "?"
            raise StudyError(f"{out}: another `lterror generate` (pid {pid}) is writing this study; wait for "
                             "it or choose another --out") from None
        try:
            fh.truncate()
            fh.write(str(os.getpid()))
            fh.flush()
        except OSError as exc:
            raise StudyError(f"{path}: cannot write the study's lock file ({exc.strerror}); {_remedy(exc)}") from None
        yield


def _refuse_links(out: Path, folders: list[str]) -> None:
    """A symbolic link as ``runs/`` or a pair folder would make lterror write, and sweep partial
    files, outside the study folder."""
    seen = set()
    for rel in folders:
        parts = Path(rel).parts
        for i in range(1, len(parts) + 1):
            p = out.joinpath(*parts[:i])
            if p not in seen and p.is_symlink():
                raise StudyError(f"{p} is a symbolic link; lterror writes and removes files only inside the study "
                                 "folder and does not follow links: make it a real folder, or choose another "
                                 "--out folder")
            seen.add(p)


# scanlines per chunk of each OpenEXR compression (by its code in the header)
_EXR_LINES = {0: 1, 1: 1, 2: 1, 3: 16, 4: 32, 5: 16, 6: 32, 7: 32, 8: 32, 9: 256}
_EXR_MAGIC = b"\x76\x2f\x31\x01"
_EXR_HEADER_MAX = 1 << 20


def _exr_problem(path: Path, size: int | None, resolution: tuple[int, int] | None) -> str | None:
    """What is wrong with a done run's EXR, from its size and its first bytes (None: nothing).

    Reads the header and the line-offset table only, and checks that the last chunk ends inside
    the file: a cut-off file is found even where its size was not recorded (older manifests).
    """
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            return "not a regular file"
        if size is not None and st.st_size != size:
            return f"{st.st_size} bytes, but {size} when it was written"
        with open(path, "rb") as fh:
            return _exr_header_problem(fh, st.st_size, resolution)
    except FileNotFoundError:
        return "the file is missing"
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"


def _exr_header_problem(fh, file_size: int, resolution: tuple[int, int] | None) -> str | None:
    data = bytearray(fh.read(4096))

    def need(n: int) -> bool:  # hold the first n bytes; False if the file or the header is shorter
        while len(data) < n:
            more = fh.read(max(n - len(data), 4096)) if n <= _EXR_HEADER_MAX else b""
            if not more:
                return False
            data.extend(more)
        return True

    def nul(start: int) -> int:
        while (i := data.find(b"\0", start)) < 0:
            if not need(len(data) + 1):
                return -1
        return i

    if not need(8) or data[:4] != _EXR_MAGIC:
        return "not an OpenEXR file (no magic number)"
    version = int.from_bytes(data[4:8], "little")
    pos, attrs = 8, {}
    while True:  # attributes: name\0 type\0 size:int32 value[size]; an empty name ends the header
        name_end = nul(pos)
        if name_end == pos:
            pos += 1
            break
        type_end = nul(name_end + 1) if name_end > 0 else -1
        if type_end < 0 or not need(type_end + 5):
            return "the header is cut off or unreadable"
        n = int.from_bytes(data[type_end + 1:type_end + 5], "little", signed=True)
        if n < 0 or not need(type_end + 5 + n):
            return "the header is cut off or unreadable"
        attrs[bytes(data[pos:name_end])] = bytes(data[type_end + 5:type_end + 5 + n])
        pos = type_end + 5 + n
    if (not {b"channels", b"compression", b"dataWindow"} <= set(attrs) or len(attrs[b"dataWindow"]) != 16
            or len(attrs[b"compression"]) != 1):
        return "the header lacks channels, compression or dataWindow"
    x0, y0, x1, y1 = (int.from_bytes(attrs[b"dataWindow"][i:i + 4], "little", signed=True) for i in range(0, 16, 4))
    width, height = x1 - x0 + 1, y1 - y0 + 1
    if resolution is not None and (width, height) != tuple(resolution):
        return f"{width}x{height} pixels, but the study renders {resolution[0]}x{resolution[1]}"
    lines = _EXR_LINES.get(attrs[b"compression"][0])
    if version & 0x1a00 or lines is None or width < 1 or height < 1:
        return None  # tiled, deep, multi-part or a newer compression: the header is all we check
    chunks = -(-height // lines)
    fh.seek(pos)
    table = fh.read(8 * chunks)
    if len(table) < 8 * chunks:
        return "cut off inside its line-offset table"
    offsets = [int.from_bytes(table[i:i + 8], "little") for i in range(0, len(table), 8)]
    last = max(offsets)
    if min(offsets) < pos + 8 * chunks or last + 8 > file_size:
        return "its line-offset table points outside the file (cut off or overwritten)"
    fh.seek(last + 4)
    n = int.from_bytes(fh.read(4), "little", signed=True)
    if n < 0 or last + 8 + n > file_size:
        return "cut off: its last scanlines are missing"
    return None


def _decode_problem(path: Path) -> str | None:
    """A full decode (``generate --verify``)."""
    from lterror.errors import InputError
    from lterror.io import read_image

    try:
        read_image(path)
    except InputError as exc:
        return f"does not decode: {exc}"
    return None


def _run_problem(path: Path, size: int | None, resolution: tuple[int, int] | None, verify: bool) -> str | None:
    problem = _exr_problem(path, size, resolution)
    if problem is None and verify:
        problem = _decode_problem(path)
    return problem
