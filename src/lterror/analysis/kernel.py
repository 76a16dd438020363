"""The analysis kernel: plain functions from (a chunk of runs, the analysis plan) to a mergeable
partial state, and a driver that only schedules chunks and merges them.

Pass 1 (:func:`decode_chunk`) decodes each run of its chunk once: its planes are added (in
float64) into the mean image, their luminance sum goes into the finite check (and the
identical-run check); with a reference, their errors go into the error accumulators at once;
without one, their region planes go to a :class:`~lterror.analysis.cache.Cache` for pass 2
(:func:`error_chunk`), which needs the mean of all runs as the reference. Both return a :class:`Partial`; partial states merge in any
order with the same numbers up to float rounding, so a chunk can run on a thread
(:class:`ThreadDriver`, the default, whose threads share the decoding at the chunks' ends:
:class:`SharedDecoding`) or elsewhere (a :class:`Plan`, a :class:`Partial` and a
:class:`~lterror.analysis.cache.FileCache` pickle).

The per-run arithmetic is :mod:`lterror.native`'s fused passes where the extension is built, else
numpy's. The numpy passes make BLAS calls per run (dot products, the batches' matrix products), and
the statistics make some either way: call the chunk functions with BLAS on one thread
(:func:`single_threaded_blas`, as ``analyze`` does; Dask's workers set ``OPENBLAS_NUM_THREADS=1``
themselves), or OpenBLAS's own threads spin against the driver's.
"""

from __future__ import annotations

import functools
import math
import sys
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from lterror.analysis.cache import Cache, FileCache, MemoryCache, open_cache
from lterror.ensemble import (BATCH, LUMINANCE_WEIGHTS, CurveSums, ErrorAccumulator, ErrorContext, MeanAccumulator,
                              curve_bin, plane, weighted_plane_into)
from lterror.errors import InputError
from lterror.io.images import EXR_SUFFIXES, open_exr
from lterror.io.runsets import Run
from lterror.region import Region
from lterror.spectrum import SpectrumOperator

__all__ = ["BIAS_GROUPS", "Cache", "FileCache", "MemoryCache", "Partial", "Plan", "SharedDecoding", "ThreadDriver",
           "batch_order", "common_shift", "decode_chunk", "decode_order", "keep_freed_heap", "read_planes", "region_luminance", "release_freed_heap", "single_threaded_blas", "with_single_threaded_blas", "error_chunk", "merge_errors", "open_cache"]

#: groups of runs for the jackknife interval of bias2 (run index mod 10)
BIAS_GROUPS = 10


def single_threaded_blas():
    """A context in which BLAS runs on one thread (threadpoolctl; a no-op without it)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # the numbers are the same, only slower
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def with_single_threaded_blas(function):
    """Run ``function`` with BLAS on one thread (:func:`single_threaded_blas`): the analysis has its
    own threads, and OpenBLAS would start its threads inside every luminance product and dot
    product of every worker, which spin waiting for each other (measured: 2x the CPU time of the
    analysis on 2 cores)."""

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        with single_threaded_blas():
            return function(*args, **kwargs)

    return wrapper


def _nothing() -> None:
    """The default progress callback."""


@dataclass(frozen=True)
class Plan:
    """What is fixed for one analysis: the runs, their shape, the region, the analysed planes
    (``"Y"``, and ``"R"``, ``"G"``, ``"B"`` with ``channels="rgb"``), the error kind and the
    radial-average operator. ``first`` is run 0's pixels, decoded to learn the shape (so that no
    run is decoded twice)."""

    runs: tuple[Run, ...]
    shape: tuple[int, int, int]
    region: Region
    planes: tuple[str, ...]
    relative: bool
    operator: SpectrumOperator
    with_reference: bool
    first: np.ndarray = field(repr=False, default=None)
    #: the local ESE's tiles of the Y plane (:class:`lterror.spectrum.TileSpectra`), or None
    tiles: object = None

    def contexts(self, reference_planes: dict[str, np.ndarray]) -> dict[str, ErrorContext]:
        """The error contexts of the planes given the reference's region planes."""
        return {ch: ErrorContext(reference_planes[ch], self.relative, self.operator) for ch in self.planes}

    def accumulators(self, contexts: dict[str, ErrorContext], *, shifts: dict | None = None,
                     curve_sink=None) -> dict[str, ErrorAccumulator]:
        """Fresh error accumulators: with a reference, with the bias groups; the Y plane keeps
        the MSE-versus-N curves (handing its bins to ``curve_sink`` where given). ``shifts``
        (:func:`common_shift`) gives every plane's shifts ``K`` and ``D``; else each accumulator
        takes its first run's."""
        groups = BIAS_GROUPS if self.with_reference else 0
        shifts = shifts or {}
        return {ch: ErrorAccumulator(contexts[ch], groups=groups, curves=ch == "Y",
                                     tiles=self.tiles if ch == "Y" else None,
                                     shift=shifts[ch][0] if ch in shifts else None,
                                     shift_d=shifts[ch][1] if ch in shifts else None,
                                     curve_sink=curve_sink if ch == "Y" else None) for ch in self.planes}


@dataclass
class Partial:
    """The mergeable state of a chunk of runs: the mean image (pass 1; None after pass 2), the
    error accumulators (after pass 1 with a reference, after pass 2 without), the runs with
    non-finite pixels (index: count) and every finite run's luminance sum."""

    mean: MeanAccumulator | None = None
    errors: dict[str, ErrorAccumulator] = field(default_factory=dict)
    nonfinite: dict[int, int] = field(default_factory=dict)
    sums: dict[int, float] = field(default_factory=dict)

    def release_buffers(self) -> None:
        """Free the error accumulators' batch buffers (:meth:`ErrorAccumulator.release_batch`)."""
        for acc in self.errors.values():
            acc.release_batch()

    def merge(self, other: "Partial") -> "Partial":
        if other.mean is not None:
            if self.mean is None:
                self.mean = other.mean
            else:
                self.mean.merge(other.mean)
        self.nonfinite.update(other.nonfinite)
        self.sums.update(other.sums)
        merge_errors(self.errors, other.errors)
        return self


def merge_errors(into: dict[str, ErrorAccumulator], other: dict[str, ErrorAccumulator]) -> dict:
    """Merge the accumulators of ``other`` into those of ``into``, plane by plane."""
    for ch, acc in other.items():
        if ch in into:
            into[ch].merge(acc)
        else:
            into[ch] = acc
    return into


def batch_order(indices: Sequence[int], *, groups: int, curves: bool) -> list[int]:
    """``indices`` in the order that fills the error accumulators' batches with runs of one bias
    group and curve bin (so that a batch's shifted sums go to one cell, with one product): by
    curve bin, then ``index mod groups``, then index. Bin by bin, a chunk is done with a bin early
    (its sum can go to a :class:`~lterror.ensemble.CurveSums` then). The order changes float
    rounding only."""
    def key(i):
        return (curve_bin(i) if curves else 0, i % groups if groups else 0, i)

    return sorted(indices, key=key)


#: glibc's mallopt parameters (malloc.h) and the values :func:`keep_freed_heap` sets: the largest
#: mmap threshold glibc's own dynamic rule reaches (32 MB on 64-bit) and twice it to trim at
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD_BYTES = 32 << 20
_heap_lock = threading.Lock()
_heap_kept = False


def keep_freed_heap() -> None:
    """Let glibc's malloc keep freed memory for reuse rather than return it to the kernel at once
    (once per process; elsewhere than glibc a no-op).

    Each decoded run's planes (three 1 MB arrays from OpenEXR) are freed a batch at a time. glibc
    trims its heap when the freed space at its top exceeds twice its mmap threshold, which starts
    at 128 KB and rises only when a larger mapped block is freed. Until something in the process
    has freed a block of 16 MB or so, every batch gives its pages back and the next run's planes
    are fresh pages: measured at 200 runs of 512 x 512 without a reference, 594 page faults per
    decoded run against 12 with the thresholds raised, and decoding 15-30 % slower. The values set
    are those glibc's dynamic rule reaches itself once a 32 MB block is freed (mmap threshold
    32 MB, trim threshold 64 MB), so a process keeps at most 64 MB more per malloc arena. Dask's
    nanny starts workers with ``MALLOC_TRIM_THRESHOLD_=65536``, which also turns glibc's adaptive
    mmap threshold off: there every array above 128 KB was a fresh mapping, twice the page faults
    of the local analysis (measured); its tasks call this first (:mod:`lterror.analysis.dask`)."""
    global _heap_kept
    with _heap_lock:
        if _heap_kept:
            return
        _heap_kept = True
        libc = _glibc()
        if libc is None:
            return
        import ctypes

        mallopt = libc.mallopt
        mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
        mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_BYTES)
        mallopt(_M_TRIM_THRESHOLD, 2 * _MMAP_THRESHOLD_BYTES)


def _glibc():
    """The process's C library where it is glibc (Linux), else None."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes  # on first use: `lterror --help` does not import it

    try:
        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version  # glibc only: mallopt's parameters and malloc_trim are its own
    except (OSError, AttributeError):
        return None
    return libc


def release_freed_heap() -> None:
    """Give the memory freed in this process back to the kernel now (glibc's ``malloc_trim``;
    elsewhere a no-op).

    :func:`keep_freed_heap` keeps freed memory for reuse during the passes. After them the
    merged threads' states (90 MB at 512 x 512 with a reference, in another thread's malloc arena)
    are not reused by what the main thread allocates, nor by the page cache the descriptor is
    written into: those would take fresh pages, which on this VM cost 0.6 ms per MB when the
    memory was in use a moment ago and 2-5 ms per MB when the host has taken it back. Measured at
    400 x 512 x 512 with a reference, the work after the passes (finishing, saving, the summary):
    0.296-0.341 s without, 0.229-0.384 s with (medians 0.31 and 0.25, six runs each)."""
    libc = _glibc()
    if libc is not None:
        libc.malloc_trim(0)


def read_planes(run: Run) -> list[np.ndarray] | None:
    """An OpenEXR run's R, G, B (or Y) channels of half or float pixels as ``(H, W)`` planes,
    decoded channel by channel as the file stores them (3 % faster than decoding them into
    interleaved RGB); None for any other run, or a file this fast path cannot read (then
    :meth:`Run.read` decodes it, or says what is wrong with it)."""
    if run.array is not None or run.path.suffix.lower() not in EXR_SUFFIXES:
        return None
    try:
        channels = open_exr(run.path, separate_channels=True).channels()
        names = "RGB" if all(c in channels for c in "RGB") else "Y"
        planes = [channels[c].pixels for c in names]
    except InputError:
        raise  # Run.read would say the same, after OpenEXR printed its warning a second time
    except Exception:  # noqa: BLE001 - Run.read says what is wrong with the file
        return None
    if all(p.dtype in (np.float16, np.float32) and p.ndim == 2 for p in planes):
        return planes
    return None


def _error_order(plan: Plan, indices: Sequence[int]) -> list[int]:
    """The order in which a chunk adds the errors of the runs ``indices``: :func:`batch_order` with
    the plan's bias groups and the curve bins."""
    return batch_order(indices, groups=BIAS_GROUPS if plan.with_reference else 0, curves=True)


def common_shift(plan: Plan, contexts: dict[str, ErrorContext], planes: Sequence[np.ndarray], spp: float, *,
                 cached: bool = False) -> dict[str, tuple[float, np.ndarray]] | None:
    """The shifts that every chunk of one pass shares: one run's ``d = Y - Y_ref`` (region plane,
    per analysed plane) as ``D`` and its ``mu = spp mean((w d)^2)`` as ``K``, what an accumulator
    takes from its first run otherwise. ``planes``: the run's channel planes (the frame's), or with
    ``cached`` its analysed planes in the region (a cache slot). Chunks with one shift merge by
    plain sums (:meth:`ErrorAccumulator.merge`) and can hand their curve bins to one
    :class:`~lterror.ensemble.CurveSums`. None where the run has a non-finite pixel there."""
    region = plan.region
    shifts = {}
    for c, ch in enumerate(plan.planes):
        ctx = contexts[ch]
        if cached:
            d = np.subtract(planes[c], ctx.reference)
        elif ch == "Y":
            y = np.empty(ctx.reference.shape)
            lum = planes[:1] if len(planes) == 1 else planes[:3]
            weighted_plane_into(lum, (1.0,) if len(planes) == 1 else LUMINANCE_WEIGHTS, y,
                                origin=(region.top, region.left))
            d = np.subtract(y, ctx.reference, out=y)
        else:
            d = np.subtract(planes["RGB".index(ch)][region.rows, region.cols], ctx.reference, dtype=np.float64)
        flat = ctx.weighted(d).reshape(-1)
        mu = spp * float(np.dot(flat, flat)) / flat.size
        if not (math.isfinite(mu) and np.isfinite(d).all()):
            return None
        shifts[ch] = (mu, d)
    return shifts


def decode_order(plan: Plan, indices: Sequence[int], *, with_contexts: bool) -> list[int]:
    """The order in which :func:`decode_chunk` takes the runs ``indices``: that of their errors
    (:func:`batch_order`) where they are added (``with_contexts``), else as given."""
    return _error_order(plan, indices) if with_contexts else list(indices)


def decode_chunk(plan: Plan, indices: Sequence[int], *, contexts: dict[str, ErrorContext] | None = None,
                 cache: Cache | None = None, progress: Callable[[], None] = _nothing,
                 shared: "SharedDecoding | None" = None, shifts: dict | None = None,
                 curves: CurveSums | None = None) -> Partial:
    """Pass 1 over the runs ``indices``: decode each once; with ``contexts`` (a reference) add its
    errors (in :func:`batch_order`), else write its region planes to ``cache``. With ``shared``
    (:meth:`ThreadDriver.decode`) a run's planes may come from another thread, and this one
    decodes other chunks' last runs once its own are done.

    OpenEXR runs are decoded as channel planes (:func:`read_planes`), other runs (arrays, .npy,
    PFM, HDR) split into planes; float32 and float64 planes are used as they are, half floats
    widened to float32 (exactly). From the planes, one pass (:mod:`lterror.native`'s kernel, else
    numpy) makes the luminance, its sum over the frame (the finite check, before the run counts)
    and, with a reference, the error and everything the accumulator needs per pixel; without one
    the luminance goes straight into the run's cache slot where the cache is memory. The mean
    image adds the planes in float64, :data:`~lterror.ensemble.BATCH` runs at a time.

    ``shifts`` and ``curves``: the shifts every chunk shares (:func:`common_shift`) and the
    :class:`~lterror.ensemble.CurveSums` the Y accumulator hands its curve bins to (the threads of
    :meth:`ThreadDriver.decode`)."""
    keep_freed_heap()
    height, width, n_channels = plan.shape
    region = plan.region
    origin = (region.top, region.left)
    part = Partial(MeanAccumulator(plan.shape, planar=True),
                   errors={} if contexts is None else plan.accumulators(
                       contexts, shifts=shifts, curve_sink=None if curves is None else curves.chunk(indices)))
    buffer = None if isinstance(cache, MemoryCache) else np.empty(region.size)
    indices = decode_order(plan, indices, with_contexts=contexts is not None)
    try:
        _decode_runs(plan, indices, part, contexts, cache, buffer, origin, progress, shared)
    except BaseException:
        if shared is not None:
            shared.abandon()
        raise
    if curves is not None:
        part.errors["Y"].flush()  # its last bins go to the CurveSums from this thread, not at the merge
    if shared is not None:
        shared.help()
    return part


def _decode_runs(plan: Plan, indices: Sequence[int], part: Partial, contexts, cache, buffer, origin,
                 progress: Callable[[], None], shared: "SharedDecoding | None") -> None:
    """The loop of :func:`decode_chunk` over its runs, into ``part``."""
    region = plan.region
    pending: list[list[np.ndarray]] = []  # decoded runs not yet in the mean (at most BATCH)
    for i in indices:
        run = plan.runs[i]
        planes = _planes(plan, run, i) if shared is None else shared.planes(i)
        lum = planes[:1] if len(planes) == 1 else planes[:3]
        weights = (1.0,) if len(planes) == 1 else LUMINANCE_WEIGHTS
        if contexts is not None:
            total = part.errors["Y"].add_planes(i, lum, weights, run.spp, origin=origin, frame_sum=True)
        else:
            out = cache.slot(i)[0] if buffer is None else buffer
            total = weighted_plane_into(lum, weights, out, origin=origin, frame_sum=True)
        # any NaN or Inf pixel in any channel makes the luminance sum non-finite (all weights are
        # positive)
        if not math.isfinite(total):
            finite = np.logical_and.reduce([np.isfinite(p) for p in planes])
            part.nonfinite[i] = int(np.count_nonzero(~finite))
            progress()
            continue
        part.sums[i] = total
        extra = [planes["RGB".index(ch)] for ch in plan.planes[1:]]
        if contexts is not None:
            for ch, p in zip(plan.planes[1:], extra):
                part.errors[ch].add_planes(i, (p,), (1.0,), run.spp, origin=origin)
        else:
            cache.write(i, [out] + [np.asarray(p[region.rows, region.cols], dtype=np.float64) for p in extra])
        pending.append(planes)
        if len(pending) == BATCH:
            part.mean.add_batch(pending)
            pending = []
        progress()
    part.mean.add_batch(pending)


def _planes(plan: Plan, run: Run, index: int) -> list[np.ndarray]:
    """Run ``index``'s channel planes ``(H, W)``, float32 or float64, checked against the plan's
    shape (fresh arrays: the mean keeps them until its batch is added)."""
    planes = None if index == 0 and plan.first is not None else read_planes(run)
    if planes is not None:
        _check_shape(plan, run, (*planes[0].shape, len(planes)), planes)
    else:
        img = plan.first if index == 0 and plan.first is not None else run.read()
        _check_shape(plan, run, img.shape)
        planes = [img[..., c] for c in range(img.shape[-1])]
    return [np.ascontiguousarray(p, dtype=p.dtype if p.dtype in (np.float32, np.float64) else np.float32)
            for p in planes]


def region_luminance(plan: Plan, index: int) -> np.ndarray:
    """Run ``index``'s luminance in the plan's region, float64, decoded again (for the single runs
    a descriptor shows, when no cache holds their planes)."""
    return plane(np.asarray(plan.runs[index].read(), dtype=np.float64)[plan.region.rows, plan.region.cols], "Y")


def _check_shape(plan: Plan, run: Run, shape: tuple[int, ...], planes: Sequence[np.ndarray] = ()) -> None:
    height, width, n_channels = plan.shape
    if tuple(shape) != tuple(plan.shape) or any(p.shape != planes[0].shape for p in planes):
        raise InputError(f"{run.path}: image is {shape[1]}x{shape[0]}x{shape[2]} but "
                         f"{plan.runs[0].path} is {width}x{height}x{n_channels}; all runs of an "
                         "ensemble must have the same size and channels")


def error_chunk(plan: Plan, indices: Sequence[int], *, contexts: dict[str, ErrorContext], cache: Cache,
                progress: Callable[[], None] = _nothing, shifts: dict | None = None,
                curves: CurveSums | None = None) -> Partial:
    """Pass 2 over the runs ``indices`` (reference-less): their errors from the cached planes,
    each run's slot released once its errors are in (:meth:`Cache.release`). ``shifts`` and
    ``curves`` as for :func:`decode_chunk`."""
    part = Partial(errors=plan.accumulators(contexts, shifts=shifts,
                                            curve_sink=None if curves is None else curves.chunk(indices)))
    for i in _error_order(plan, indices):
        slot = cache.read(i)
        for c, ch in enumerate(plan.planes):
            part.errors[ch].add(i, slot[c], plan.runs[i].spp)
        del slot  # the accumulators copy what they keep (their batch buffers)
        cache.release(i)
        progress()
    if curves is not None:
        part.errors["Y"].flush()
    return part


class SharedDecoding:
    """Decoding shared between the chunks of one pass 1 on threads.

    Each chunk keeps its runs and adds them in its own order, so the numbers do not depend on
    which thread was faster; only the decoding, three quarters of a run's time, moves. A thread
    whose chunk is done (:meth:`help`) decodes the next runs of the chunk with the most left, just
    ahead of that chunk's own thread, which takes their planes (:meth:`planes`) instead of decoding
    them; at most :attr:`AHEAD` runs per chunk wait decoded, so memory stays bounded whatever the
    threads' speeds. The threads then end within about one decode of each other: without it the
    stripes ended up to 0.1 s apart at 400 x 512 x 512 and up to 0.8 s at 4000 x 256 x 256 (a
    thread slowed by page faults or by the main thread's work)."""

    #: decoded runs a chunk may have waiting for its thread (each 3 MB at 512 x 512 RGB float32)
    AHEAD = BATCH

    def __init__(self, plan: Plan, orders: Sequence[Sequence[int]]):
        self.plan = plan
        self.orders = [list(o) for o in orders]
        self.where = {i: (c, pos) for c, order in enumerate(self.orders) for pos, i in enumerate(order)}
        self.ahead = [0] * len(self.orders)  # positions below are taken by its thread or a helper
        self.waiting = [0] * len(self.orders)  # runs decoded (or being decoded) for it, not yet taken
        self.decoded: dict[int, Future] = {}
        self.changed = threading.Condition()

    def planes(self, index: int) -> list[np.ndarray]:
        """Run ``index``'s planes for its own chunk's thread: decoded here, or by a helper."""
        chunk, pos = self.where[index]
        with self.changed:
            future = self.decoded.pop(index, None)
            self.ahead[chunk] = max(self.ahead[chunk], pos + 1)
            if future is not None:
                self.waiting[chunk] -= 1
                self.changed.notify_all()
        if future is None:
            return _planes(self.plan, self.plan.runs[index], index)
        return future.result()  # a helper's error in decoding is raised here, for this run

    def help(self) -> None:
        """Decode other chunks' next runs until none is left to take."""
        while True:
            with self.changed:
                left = [len(o) - a for o, a in zip(self.orders, self.ahead)]
                chunk = max(range(len(left)), key=left.__getitem__)
                if left[chunk] <= 0:
                    return
                if self.waiting[chunk] >= self.AHEAD:
                    self.changed.wait()
                    continue
                index = self.orders[chunk][self.ahead[chunk]]
                self.ahead[chunk] += 1
                self.waiting[chunk] += 1
                future = self.decoded[index] = Future()
            try:
                future.set_result(_planes(self.plan, self.plan.runs[index], index))
            except BaseException as exc:  # noqa: BLE001 - raised in the run's own chunk
                future.set_exception(exc)

    def abandon(self) -> None:
        """A chunk failed: the pass ends with its error, so nothing more is decoded for it."""
        with self.changed:
            self.ahead = [len(o) for o in self.orders]
            self.changed.notify_all()


class ThreadDriver:
    """Runs a chunk function on ``workers`` threads (decoding, FFTs and numpy release the GIL):
    the items are striped over the threads, one chunk per thread, and the results come back in
    thread order for the caller to merge."""

    def __init__(self, workers: int):
        self.workers = max(1, int(workers))

    def stripes(self, items: Sequence[int]) -> list[list[int]]:
        """The chunks: every ``workers``-th item, one chunk per thread."""
        stripes = [list(items[k::self.workers]) for k in range(self.workers)]
        return [s for s in stripes if s] or [[]]

    def map(self, chunk: Callable[[Sequence[int]], object], items: Sequence[int]) -> list:
        stripes = self.stripes(items)
        if len(stripes) == 1:
            return [chunk(stripes[0])]
        with ThreadPoolExecutor(max_workers=len(stripes), thread_name_prefix="lterror") as pool:
            return [f.result() for f in [pool.submit(chunk, s) for s in stripes]]

    def decode(self, plan: Plan, items: Sequence[int], *, contexts: dict[str, ErrorContext] | None = None,
               cache: Cache | None = None, progress: Callable[[], None] = _nothing,
               stream_curves: bool = False) -> list[Partial]:
        """Pass 1 (:func:`decode_chunk`) over ``items``, one chunk per thread, with the decoding
        shared at the chunks' ends (:class:`SharedDecoding`); the partial states in thread order.

        ``stream_curves`` (with ``contexts``, fresh accumulators): the chunks share the shifts of
        run 0 (``plan.first``; :func:`common_shift`) and make the MSE-versus-N curves as they go
        (:class:`~lterror.ensemble.CurveSums`), where run 0 is one of ``items`` and finite."""
        stripes = self.stripes(items)
        shared = None
        if len(stripes) > 1:
            shared = SharedDecoding(plan, [decode_order(plan, s, with_contexts=contexts is not None)
                                           for s in stripes])
        shifts = curves = None
        if stream_curves and contexts is not None and plan.first is not None and 0 in items:
            shifts, curves = self._streamed(plan, contexts, stripes, _planes(plan, plan.runs[0], 0), plan.runs[0].spp,
                                            cached=False)
        return self.map(lambda chunk: decode_chunk(plan, chunk, contexts=contexts, cache=cache, progress=progress,
                                                   shared=shared, shifts=shifts, curves=curves), items)

    def errors(self, plan: Plan, items: Sequence[int], *, contexts: dict[str, ErrorContext], cache: Cache,
               progress: Callable[[], None] = _nothing) -> list[Partial]:
        """Pass 2 (:func:`error_chunk`) over ``items``, one chunk per thread, sharing the shifts of
        the first item's cached planes and making the curves as they go (as :meth:`decode` with
        ``stream_curves``); the partial states in thread order."""
        shifts = curves = None
        if items:
            first = items[0]
            shifts, curves = self._streamed(plan, contexts, self.stripes(items), cache.read(first),
                                            plan.runs[first].spp, cached=True)
        return self.map(lambda chunk: error_chunk(plan, chunk, contexts=contexts, cache=cache, progress=progress,
                                                  shifts=shifts, curves=curves), items)

    @staticmethod
    def _streamed(plan: Plan, contexts, stripes, planes, spp: float, *, cached: bool):
        """The shared shifts and the :class:`~lterror.ensemble.CurveSums` of a pass (None, None
        where the run giving the shifts is not finite)."""
        shifts = common_shift(plan, contexts, planes, spp, cached=cached)
        if shifts is None:
            return None, None
        return shifts, CurveSums([_error_order(plan, s) for s in stripes], contexts["Y"].weighted(shifts["Y"][1]))
