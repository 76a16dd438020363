"""The reference-less analysis cache: one slot of float64 region planes per run.

Without a reference, pass 1 decodes every run once and stores its analysis-region planes
(lossless float64); pass 2 computes the errors from them against the mean of all runs. The cache
holds ``8 x planes x region pixels x N`` bytes (0.84 GB for 400 runs of 512 x 512 luminance).

Two places, one interface (``write``, ``read``, ``close``, ``where``, ``nbytes``):

- :class:`MemoryCache`: an anonymous private mapping, made resident slot by slot, each chunk in
  transparent huge pages or 4 KB pages, whichever was faster to touch so far (which one is depends
  on the machine and its history: :class:`_Residency`).
- :class:`FileCache`: a temporary file with its blocks allocated up front, written with
  ``pwrite`` and read back memory-mapped one slot at a time, so resident memory does not grow
  with N. It pickles (by path), so that worker processes on the same machine can share it.

:func:`open_cache` keeps the cache in memory when it is under a quarter of the available memory
(and no folder was asked for), else in a file.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import tempfile
import threading
import time
from typing import Sequence

import numpy as np

from lterror.errors import InputError

#: the memory cache is used while it is at most this share of the available memory
MEMORY_SHARE = 0.25


def available_memory() -> int:
    """Bytes of memory available to new allocations (``MemAvailable`` of /proc/meminfo; elsewhere
    the free physical pages)."""
    with contextlib.suppress(OSError, ValueError, IndexError):
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    with contextlib.suppress(OSError, ValueError, AttributeError):
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    return 0


def _gigabytes(nbytes: int) -> str:
    return f"{nbytes / 1e9:.2f} GB"


class Cache:
    """The interface of both caches: ``n`` slots of float64 planes of ``shape`` = (planes, h, w)."""

    shape: tuple[int, ...]
    slot_bytes: int
    n: int

    @property
    def nbytes(self) -> int:
        return self.n * self.slot_bytes

    @property
    def where(self) -> str:
        """Where the cache lives, for the progress line and the benchmark."""
        raise NotImplementedError

    def write(self, index: int, planes: Sequence[np.ndarray]) -> None:
        """Store run ``index``'s region planes (float64, or converted exactly)."""
        raise NotImplementedError

    def read(self, index: int) -> np.ndarray:
        """Run ``index``'s planes, ``shape``, float64 (a read-only view where possible)."""
        raise NotImplementedError

    def release(self, index: int) -> None:
        """Run ``index``'s planes are not needed any more: the cache may give their memory back
        before :meth:`close` (:meth:`MemoryCache.release`); a file cache keeps them."""

    def released(self, index: int) -> bool:
        """Whether :meth:`release` made run ``index``'s planes unreadable."""
        return False

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


#: the memory cache is made resident in chunks of this many bytes, each just before its first use
CHUNK_BYTES = 32 << 20
#: the page size in use changes when the other one was this much faster to touch
SWITCH_RATIO = 1.5


def _touch(pages: np.ndarray) -> None:
    """Make the fresh pages of ``pages`` (uint8, writable) resident, taking their page faults
    without the GIL: :mod:`lterror.native`'s ``populate_pages`` (one ``MADV_POPULATE_WRITE``: 838 MB
    in 0.20-0.21 s against 0.26 s by one write per page, measured), else its ``touch_pages`` (a
    zero byte per 4 KB page); without the kernel ctypes' ``memset`` of the whole range, which
    releases the GIL too. (numpy's strided assignment keeps the GIL for fewer than 500 elements,
    so with 256 x 256 slots of 128 pages the other thread's Python waited on every fault: 4000
    runs of 256 x 256 reference-less took 7.6-10.8 s against 6.7-7.3 s, alternating.)"""
    from lterror import native

    if native.kernel is not None:
        if not native.kernel.populate_pages(pages):
            native.kernel.touch_pages(pages, 4096)
    else:
        import ctypes

        ctypes.memset(pages.ctypes.data, 0, pages.nbytes)


def _release(mapping: mmap.mmap, pages: np.ndarray, begin: int) -> None:
    """Give the whole pages of ``pages`` (a view of ``mapping`` from byte ``begin``) back to the
    system: :mod:`lterror.native`'s ``release_pages`` (without the GIL), else the mapping's own
    ``madvise`` (with it); nothing where neither can."""
    from lterror import native

    if native.kernel is not None and native.kernel.release_pages(pages):
        return
    if hasattr(mmap, "MADV_DONTNEED"):
        with contextlib.suppress(OSError, ValueError):
            mapping.madvise(mmap.MADV_DONTNEED, begin, pages.nbytes // mmap.PAGESIZE * mmap.PAGESIZE)


def _slot_chunks(index, slot_bytes: int):
    """The first and last chunk (of :data:`CHUNK_BYTES`) that slot(s) ``index`` overlap."""
    return index * slot_bytes // CHUNK_BYTES, ((index + 1) * slot_bytes - 1) // CHUNK_BYTES


class _Residency:
    """Makes a :class:`MemoryCache` resident slot by slot, each chunk of :data:`CHUNK_BYTES` in
    transparent huge pages or in 4 KB pages, whichever was faster to touch so far.

    What fresh memory costs depends on the machine and on what it did just before: on the 2-core
    VM touching 838 MB took 1.6 s in huge pages and 0.28 s in 4 KB pages in one process, and 0.10 s
    against 0.27 s in the next (a guest whose freed memory the host had backed already). So a
    chunk is advised one way when its first slot is asked for, and each slot is made resident
    (:func:`_touch`) by the thread that writes it, timed: the first two chunks try both ways,
    then the faster one is used until it becomes :data:`SWITCH_RATIO` times slower than the
    other's last measurement. Threads touch their own slots at the same time, without the GIL
    (:func:`_touch`; only the advice and the bookkeeping take a lock)."""

    def __init__(self, mapping: mmap.mmap, nbytes: int):
        self.mapping, self.nbytes = mapping, nbytes
        self.lock = threading.Lock()
        self.kind: dict[int, bool] = {}  # chunk -> advised as huge pages
        # seconds per byte of each kind, over its last CHUNK_BYTES touched: a huge page's fault is
        # paid by the first slot that touches it, so one slot's time says little
        self.window: dict[bool, list[tuple[float, int]]] = {True: [], False: []}
        self.rate = {True: None, False: None}
        self.can_advise = hasattr(mmap, "MADV_HUGEPAGE")
        self.used = {True: 0, False: 0}  # chunks of each kind, for `where`
        self._last: bool | None = None

    def _choice(self) -> bool:
        huge, small = self.rate[True], self.rate[False]
        if not self.can_advise or self.used[True] and huge is None:
            return False
        if huge is None:
            return True
        if small is None:
            return False
        if self._last is False:
            return huge * SWITCH_RATIO < small
        return huge < small * SWITCH_RATIO

    def _advise(self, chunk: int) -> bool:
        begin = chunk * CHUNK_BYTES
        huge = self._choice()
        if huge:
            try:
                self.mapping.madvise(mmap.MADV_HUGEPAGE, begin, min(self.nbytes, begin + CHUNK_BYTES) - begin)
            except OSError:
                self.can_advise, huge = False, False
        self.kind[chunk] = self._last = huge
        self.used[huge] += 1
        return huge

    def ensure(self, start: int, stop: int) -> None:
        """Make bytes ``[start, stop)`` (one slot) resident."""
        chunks = range(start // CHUNK_BYTES, (stop - 1) // CHUNK_BYTES + 1)
        with self.lock:
            kinds = [self.kind[c] if c in self.kind else self._advise(c) for c in chunks]
        pages = np.frombuffer(self.mapping, dtype=np.uint8, count=stop - start, offset=start)
        t = time.perf_counter()
        _touch(pages)
        elapsed = time.perf_counter() - t
        del pages
        if len(set(kinds)) == 1:
            with self.lock:
                window = self.window[kinds[0]]
                window.append((elapsed, stop - start))
                while sum(b for _, b in window[1:]) >= CHUNK_BYTES:
                    window.pop(0)
                self.rate[kinds[0]] = sum(t for t, _ in window) / sum(b for _, b in window)


class MemoryCache(Cache):
    """The cache in anonymous memory, made resident chunk by chunk in huge or 4 KB pages
    (:class:`_Residency`).

    Threads of this process share it; it cannot be sent to another process (pickling it raises
    ``TypeError``: use a :class:`FileCache` there)."""

    def __init__(self, n: int, shape: tuple[int, ...]):
        self.n, self.shape = int(n), tuple(int(s) for s in shape)
        self.slot_bytes = int(np.prod(self.shape)) * 8
        self._map = mmap.mmap(-1, max(1, self.nbytes), flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
        self._residency = _Residency(self._map, max(1, self.nbytes))
        self._resident: set[int] = set()  # slots touched (each is written by one thread)
        self._array = np.frombuffer(self._map, dtype=np.float64, count=self.nbytes // 8).reshape(
            (self.n, *self.shape))
        # slots not yet released per chunk of CHUNK_BYTES (a slot may span chunks)
        first, last = _slot_chunks(np.arange(self.n), self.slot_bytes)
        chunks = np.arange((max(1, self.nbytes) - 1) // CHUNK_BYTES + 1)
        self._left = (np.searchsorted(first, chunks, side="right")
                      - np.searchsorted(last, chunks, side="left")).tolist()
        self._released: set[int] = set()
        self._release_lock = threading.Lock()

    @property
    def where(self) -> str:
        used = self._residency.used
        huge = f" ({used[True]} of {sum(used.values())} chunks in huge pages)" if used[True] else ""
        return f"{_gigabytes(self.nbytes)} in memory" + huge

    @property
    def huge_pages(self) -> bool:
        """Whether any of the cache is in transparent huge pages."""
        return bool(self._residency.used[True])

    def slot(self, index: int) -> np.ndarray:
        """Run ``index``'s slot itself, writable: a pass may compute its planes straight into it
        (made resident on first use)."""
        if index not in self._resident:
            self._residency.ensure(index * self.slot_bytes, (index + 1) * self.slot_bytes)
            self._resident.add(index)
        return self._array[index]

    def write(self, index: int, planes: Sequence[np.ndarray]) -> None:
        slot = self.slot(index)
        for c, p in enumerate(planes):
            dest = slot[c]
            if not (isinstance(p, np.ndarray) and p.ctypes.data == dest.ctypes.data
                    and p.strides == dest.strides):  # computed in place already (kernel)
                np.copyto(dest, p)

    def read(self, index: int) -> np.ndarray:
        if index in self._released:
            raise ValueError(f"MemoryCache.read: run {index}'s slot was released")
        view = self._array[index]
        view.flags.writeable = False  # this view only; the slot stays writable through slot()
        return view

    def release(self, index: int) -> None:
        """Run ``index``'s slot is not needed any more. Each chunk whose slots all are goes back to
        the system now, on the calling thread and without the GIL (pass 2's threads release
        the chunks they finish), rather than the whole mapping at :meth:`close` on one thread:
        unmapping 2.1 GB of 4 KB pages took 0.18 s there. A released slot cannot be read again
        (``ValueError``)."""
        with self._release_lock:
            if index in self._released:
                return
            self._released.add(index)
            first, last = _slot_chunks(index, self.slot_bytes)
            done = []
            for c in range(first, last + 1):
                self._left[c] -= 1
                if self._left[c] == 0:
                    done.append(c)
        for c in done:
            begin = c * CHUNK_BYTES
            pages = np.frombuffer(self._map, dtype=np.uint8, count=min(self.nbytes, begin + CHUNK_BYTES) - begin,
                                  offset=begin)
            _release(self._map, pages, begin)
            del pages

    def released(self, index: int) -> bool:
        return index in self._released

    def close(self) -> None:
        # views handed out keep the mapping alive until they are dropped; the memory goes back
        # to the system when the last one goes
        self._array, mapping, self._map = None, self._map, None
        if mapping is not None:
            with contextlib.suppress(BufferError):
                mapping.close()

    def __reduce__(self):
        raise TypeError("MemoryCache lives in this process's memory and cannot be sent to another "
                        "process; open a FileCache (open_cache(..., memory=False)) for that")


class FileCache(Cache):
    """The cache in a temporary file (see the module docstring); the creating process owns the
    file and removes it on :meth:`close`, a copy unpickled elsewhere only opens it."""

    def __init__(self, n: int, shape: tuple[int, ...], directory: str | os.PathLike | None = None):
        self.n, self.shape = int(n), tuple(int(s) for s in shape)
        self.slot_bytes = int(np.prod(self.shape)) * 8
        self.owner = True
        folder = None if directory is None else str(directory)
        self.fd, self.path = tempfile.mkstemp(prefix="lterror-cache-", suffix=".f64", dir=folder)
        try:
            # allocate the file's blocks up front: ext4 then writes 10x faster than into a sparse
            # file (measured), and a full disk is reported now rather than half-way through
            os.posix_fallocate(self.fd, 0, max(1, self.nbytes))
        except OSError as exc:
            self.close()
            raise InputError(f"cannot create the analysis cache of {_gigabytes(self.nbytes)} in "
                             f"{folder or tempfile.gettempdir()} ({exc}); free disk space or pass "
                             "cache_dir= / --cache-dir") from None

    @property
    def where(self) -> str:
        return f"{_gigabytes(self.nbytes)} in file {self.path}"

    def __getstate__(self):
        return {"n": self.n, "shape": self.shape, "slot_bytes": self.slot_bytes, "path": self.path}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.owner = False
        self.fd = os.open(self.path, os.O_RDWR)

    def write(self, index: int, planes: Sequence[np.ndarray]) -> None:
        offset = index * self.slot_bytes
        for p in planes:
            data = np.ascontiguousarray(p, dtype=np.float64)
            written = os.pwrite(self.fd, data, offset)
            if written != data.nbytes:
                raise InputError(f"{self.path}: short write to the analysis cache (disk full?); "
                                 "free disk space or pass --cache-dir")
            offset += data.nbytes

    def read(self, index: int) -> np.memmap:
        return np.memmap(self.path, dtype=np.float64, mode="r", offset=index * self.slot_bytes,
                         shape=self.shape)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.fd)
        if self.owner:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)


def in_memory(nbytes: int, directory: str | os.PathLike | None = None) -> bool:
    """Whether :func:`open_cache` keeps a cache of ``nbytes`` in memory (no ``directory`` asked
    for, and at most :data:`MEMORY_SHARE` of :func:`available_memory`)."""
    return directory is None and nbytes <= MEMORY_SHARE * available_memory()


def planned_place(nbytes: int, directory: str | os.PathLike | None = None) -> str:
    """Where :func:`open_cache` would keep a cache of ``nbytes``, in words (for a benchmark)."""
    if in_memory(nbytes, directory):
        return "in memory"
    return f"in a file in {directory or tempfile.gettempdir()}"


def open_cache(n: int, shape: tuple[int, ...], *, directory: str | os.PathLike | None = None,
               memory: bool | None = None) -> Cache:
    """The cache for ``n`` runs of region planes ``shape`` = (planes, height, width).

    ``memory=None`` (the default) chooses: in memory when no ``directory`` is given and the cache
    is at most :data:`MEMORY_SHARE` of :func:`available_memory`, else a file in ``directory`` (the
    system's temporary folder by default). ``True`` or ``False`` forces one.
    """
    if memory is None:
        memory = in_memory(int(n) * int(np.prod(shape)) * 8, directory)
    return MemoryCache(n, shape) if memory else FileCache(n, shape, directory)
