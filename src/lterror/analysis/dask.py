"""The analysis on a Dask cluster: the kernel's chunk functions as tasks, merged in a tree.

The runs are cut into chunks (about :data:`CHUNKS_PER_WORKER` per worker thread, so a slow node
does not hold up the end; see :func:`_chunks`); each chunk is one task calling
:func:`~lterror.analysis.kernel.decode_chunk` on a worker, and the chunks' mergeable
:class:`~lterror.analysis.kernel.Partial` states are combined pairwise by tasks on the workers
(:meth:`Partial.merge`, a tree of depth log2(chunks)), so only the final state comes to the
client. The :class:`~lterror.analysis.kernel.Plan` (with run 0's pixels) and the error contexts go
to every worker once (``scatter(broadcast=True)``). The runs' files must be readable on every
worker (the shared folder of docs/cluster.md). The merged numbers differ from the local analysis
only by the order of float64 sums (equal to 1e-12 of each array's largest magnitude; tested).

Reference-less analyses need the mean of all runs before any error, so two passes. Two ways:

``keep=True`` (the default)
    Pass 1 keeps each chunk's float64 region planes in a cache on its worker (the kernel's
    :func:`~lterror.analysis.cache.open_cache`: memory while small, else the worker's temporary
    folder) between the passes; pass 2's task for a chunk is pinned
    to that worker and reads the planes (:func:`~lterror.analysis.kernel.error_chunk`), and the
    best, median and worst runs' planes come from there too. Each run is decoded once, as locally.
    A worker lost between the passes costs only the decoding of its chunks again (its pass-2
    tasks run elsewhere and decode).
``keep=False``
    Pass 2 decodes every run again (``decode_chunk`` with the mean as the reference): no worker
    disk, twice the decoding. docs/cluster.md has the measured times of both.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import uuid
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from lterror.analysis.kernel import (BIAS_GROUPS, Partial, Plan, decode_chunk, error_chunk, keep_freed_heap,
                                     open_cache, region_luminance, single_threaded_blas)

__all__ = ["CHUNKS_PER_WORKER", "DaskPasses"]

#: chunks per worker thread: enough for the faster workers to take over the slower ones' share
CHUNKS_PER_WORKER = 4

# ---------------------------------------------------------------------------------------------
# worker side

#: (analysis, chunk) -> the chunk's cache on this worker, between the two reference-less passes
_CACHES: dict[tuple[str, int], "_ChunkCache"] = {}
_CACHES_LOCK = threading.Lock()


class _ChunkCache:
    """The cache of one chunk's runs only (:func:`~lterror.analysis.cache.open_cache`: in the
    worker's memory while small, else in its temporary folder), its slots in chunk order, addressed
    by the runs' indices in the whole analysis."""

    def __init__(self, indices: Sequence[int], shape: tuple[int, ...]):
        self.cache = open_cache(len(indices), shape)
        self.slots = {int(i): k for k, i in enumerate(indices)}

    def write(self, index: int, planes) -> None:
        self.cache.write(self.slots[index], planes)

    def read(self, index: int) -> np.ndarray:
        return self.cache.read(self.slots[index])

    def release(self, index: int) -> None:
        """Kept: the shown runs' planes are read from here after pass 2 (:func:`_plane`)."""

    def close(self) -> None:
        self.cache.close()


class _NoCache:
    """Where pass 1 of ``keep=False`` puts the planes: nowhere (pass 2 decodes again)."""

    def write(self, index, planes) -> None:
        pass


def _one_blas_thread(function):
    """Run a task with BLAS on one thread, as the local analysis does (a worker has its own
    threads; nanny-started workers have OPENBLAS_NUM_THREADS=1 already, others may not)."""
    import functools

    @functools.wraps(function)
    def task(*args, **kwargs):
        keep_freed_heap()  # the nanny's MALLOC_TRIM_THRESHOLD_ would otherwise map every plane afresh
        with single_threaded_blas():
            return function(*args, **kwargs)

    return task


@_one_blas_thread
def _decode(plan: Plan, indices: list[int], contexts, key: tuple[str, int] | None) -> Partial:
    if contexts is not None or key is None:
        return decode_chunk(plan, indices, contexts=contexts, cache=None if contexts is not None else _NoCache())
    cache = _ChunkCache(indices, (len(plan.planes), plan.region.height, plan.region.width))
    with _CACHES_LOCK:
        _CACHES[key] = cache
    return decode_chunk(plan, indices, contexts=None, cache=cache)


@_one_blas_thread
def _errors(plan: Plan, indices: list[int], contexts, key: tuple[str, int] | None) -> Partial:
    with _CACHES_LOCK:
        cache = None if key is None else _CACHES.get(key)
    if cache is not None:
        return error_chunk(plan, indices, contexts=contexts, cache=cache)
    # not kept, or kept on a worker that was lost: decode the chunk again, against the mean
    return Partial(errors=decode_chunk(plan, indices, contexts=contexts).errors)


def _plane(plan: Plan, index: int, key: tuple[str, int] | None) -> np.ndarray:
    with _CACHES_LOCK:
        cache = None if key is None else _CACHES.get(key)
    if cache is not None:
        return np.array(cache.read(index)[0])
    return region_luminance(plan, index)


def _merge_partials(a: Partial, b: Partial) -> Partial:
    return a.merge(b)


def _drop(analysis: str) -> int:
    with _CACHES_LOCK:
        caches = [_CACHES.pop(k) for k in [k for k in _CACHES if k[0] == analysis]]
    for c in caches:
        c.close()
    return len(caches)


# ---------------------------------------------------------------------------------------------
# client side


def _chunks(indices: Sequence[int], pieces: int, *, with_reference: bool) -> list[list[int]]:
    """``indices`` in about ``pieces`` chunks whose runs fill the accumulators' batches
    (:func:`~lterror.analysis.kernel.batch_order`): with a reference, striped over a multiple of
    the bias groups (a chunk's runs then share their group); without one, contiguous (a chunk's
    runs then share their MSE-versus-N bins)."""
    indices = list(indices)
    if with_reference:
        stripes = BIAS_GROUPS * max(1, math.ceil(pieces / BIAS_GROUPS))
        return [c for c in (indices[k::stripes] for k in range(stripes)) if c]
    size = max(1, math.ceil(len(indices) / max(1, pieces)))
    return [indices[k:k + size] for k in range(0, len(indices), size)]


class DaskPasses:
    """The passes of one analysis on a :class:`distributed.Client` (see the module docstring).

    Use :meth:`decode` (pass 1, with or without the reference's contexts), then without a
    reference :meth:`errors` (pass 2) and :meth:`planes`; :meth:`close` drops the workers' caches.
    """

    def __init__(self, client, plan: Plan, *, keep: bool = True):
        # a worker's working folder is not the client's: the runs by absolute paths
        plan = dataclasses.replace(plan, runs=tuple(
            r if r.array is not None else dataclasses.replace(r, path=Path(r.path).absolute()) for r in plan.runs))
        self.client = client
        self.plan = plan
        self.keep = keep and not plan.with_reference
        self.id = uuid.uuid4().hex
        self._plan = client.scatter(plan, broadcast=True, hash=False)
        slots = max(1, sum(client.nthreads().values()))
        self._chunks = _chunks(range(len(plan.runs)), CHUNKS_PER_WORKER * slots, with_reference=plan.with_reference)
        self._where: dict[int, str] = {}  # chunk -> the worker holding its cache

    def _key(self, k: int) -> tuple[str, int] | None:
        return (self.id, k) if self.keep else None

    def _reduce(self, futures: list, merge: Callable):
        """Merge the futures' results pairwise on the workers; the one result."""
        while len(futures) > 1:
            pairs = [self.client.submit(merge, a, b, pure=False) for a, b in zip(futures[::2], futures[1::2])]
            futures = pairs + ([futures[-1]] if len(futures) % 2 else [])
        return futures[0].result()

    def _track(self, futures: list, sizes: list[int], progress: Callable[[], None]) -> None:
        from distributed import as_completed

        size = {f.key: n for f, n in zip(futures, sizes)}
        for f in as_completed(futures):
            if f.status == "error":
                f.result()  # raise the worker's exception here (an InputError naming the run)
            for _ in range(size[f.key]):
                progress()

    def decode(self, contexts, *, progress: Callable[[], None] = lambda: None) -> Partial:
        """Pass 1 over all runs: the merged :class:`Partial` (with the errors given ``contexts``)."""
        ctx = None if contexts is None else self.client.scatter(contexts, broadcast=True, hash=False)
        futures = [self.client.submit(_decode, self._plan, chunk, ctx, self._key(k), pure=False)
                   for k, chunk in enumerate(self._chunks)]
        self._track(futures, [len(c) for c in self._chunks], progress)
        if self.keep:  # before any merge copies the results: who computed each chunk
            holders = self.client.who_has(futures)
            self._where = {k: next(iter(holders[f.key])) for k, f in enumerate(futures) if holders.get(f.key)}
        return self._reduce(futures, _merge_partials)

    def errors(self, contexts, kept: Sequence[int], *, progress: Callable[[], None] = lambda: None) -> Partial:
        """Pass 2 (reference-less) over the runs ``kept``: the merged :class:`Partial` of their errors."""
        ctx = self.client.scatter(contexts, broadcast=True, hash=False)
        kept_set = set(kept)
        futures, sizes = [], []
        for k, chunk in enumerate(self._chunks):
            mine = [i for i in chunk if i in kept_set]
            if not mine:
                continue
            where = {"workers": [self._where[k]], "allow_other_workers": True} if k in self._where else {}
            futures.append(self.client.submit(_errors, self._plan, mine, ctx, self._key(k), pure=False, **where))
            sizes.append(len(mine))
        self._track(futures, sizes, progress)
        return self._reduce(futures, _merge_partials)

    def planes(self, indices: Sequence[int]) -> dict[int, np.ndarray]:
        """The Y region planes of the runs ``indices`` (the best, median and worst runs the
        descriptor shows): from the workers' caches where kept, else decoded on the workers."""
        chunk_of = {i: k for k, chunk in enumerate(self._chunks) for i in chunk}
        futures = {}
        for i in indices:
            k = chunk_of[i]
            where = {"workers": [self._where[k]], "allow_other_workers": True} if k in self._where else {}
            futures[i] = self.client.submit(_plane, self._plan, i, self._key(k), pure=False, **where)
        return {i: f.result() for i, f in futures.items()}

    def close(self) -> None:
        if self.keep:
            try:
                self.client.run(_drop, self.id)
            except Exception:  # noqa: BLE001 - a cluster gone: its caches went with it
                pass
