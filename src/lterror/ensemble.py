"""The descriptor's mathematics as mergeable accumulators (METHOD.md sections 3 and 4).

The analysis streams over runs in two passes. Pass 1 (:class:`MeanAccumulator`) sums the decoded
images for the mean image (the reference in reference-less mode). Pass 2 (:class:`ErrorAccumulator`)
turns each run's analysis-region plane into its error image and accumulates everything the
descriptor needs. Both are partial states: a chunk of runs can be accumulated anywhere (a thread,
a process, a Dask worker) and the states merged in any order give the same descriptor up to float
rounding. Memory grows with the number of runs only by the per-run MSE and the ``bins``-long radial
average of each run.

Time normalisation. The error image of run ``n`` is
``E_n = (Y_n - Y_ref) * sqrt(tau * spp_n)`` (divided by ``Y_ref + 0.001`` for relative error),
where ``tau`` is the mean time per sample over *all* kept runs. ``tau`` is only known once the set
of runs is final, so the accumulators work with ``tau = 1`` and :meth:`ErrorAccumulator.finalize`
scales by ``tau`` (``m_n``, spectra, ``V``) and ``tau**2`` (covariance), which is exact.
"""

from __future__ import annotations

import math
import threading
from collections import Counter
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from lterror import native
from lterror.spectrum import SpectrumOperator, _rfft2

#: luminance weights of METHOD.md 3.1 (Rec. 709 primaries, as in the authors' code)
LUMINANCE_WEIGHTS = np.array([0.212671, 0.715160, 0.072169], dtype=np.float64)
#: epsilon of the relative error, E / (Y_ref + RELATIVE_EPSILON)
RELATIVE_EPSILON = 0.001
#: percentile edges of the six ensemble groups G1..G6 (METHOD.md 3.11)
BAND_EDGES = (0.1, 0.2, 0.5, 0.8, 0.9)
BAND_NAMES = ("0-10%", "10-20%", "20-50%", "50-80%", "80-90%", "90-100%")


def luminance(image: np.ndarray, *, out: np.ndarray | None = None) -> np.ndarray:
    """Luminance ``Y = 0.212671 R + 0.715160 G + 0.072169 B`` in float64.

    A one-channel image (``(H, W)`` or ``(H, W, 1)``) is its own luminance. ``out`` (float64,
    ``(H, W)``) receives the result instead of a new array (the analysis reuses one per thread).
    """
    img = np.asarray(image)
    if img.ndim == 2 or img.shape[-1] == 1:
        y = img if img.ndim == 2 else img[..., 0]
        if out is None:
            return y.astype(np.float64)
        out[...] = y
        return out
    return np.matmul(img[..., :3], LUMINANCE_WEIGHTS, out=out)


def _weighted_plane(planes, weights, origin: tuple[int, int], shape: tuple[int, int],
                    frame_sum: bool) -> tuple[np.ndarray, float]:
    """numpy: ``sum_c weights[c] planes[c]`` in float64, its ``shape`` region at ``origin`` and the
    sum over the region (or the whole frame with ``frame_sum``)."""
    top, left = origin
    rows, cols = slice(top, top + shape[0]), slice(left, left + shape[1])
    source = planes if frame_sum else [p[rows, cols] for p in planes]
    y = np.zeros(source[0].shape)
    for w, p in zip(weights, source):
        y += w * p.astype(np.float64) if w != 1.0 else p
    region = y[rows, cols] if frame_sum else y
    return np.ascontiguousarray(region), float(y.sum())


def weighted_plane_into(planes, weights, out: np.ndarray, *, origin: tuple[int, int] = (0, 0),
                        frame_sum: bool = False) -> float:
    """``out`` (float64, the region's ``(h, w)``) = ``sum_c weights[c] planes[c]`` cropped at
    ``origin``; returns its sum over the region, or over the whole frame with ``frame_sum`` (the
    analysis's finite check of a run, before it is counted). One fused pass with
    :mod:`lterror.native`'s kernel."""
    kernel = native.kernel
    if kernel is None:
        region, total = _weighted_plane(planes, weights, origin, out.shape, frame_sum)
        out[...] = region
        return total
    height, width = planes[0].shape
    total, _, _ = kernel.luminance_errors(planes, weights, height, width, origin[0], origin[1], None, None, None,
                                          False, out, None, frame_sum)
    return total


def _written_zeros(shape) -> np.ndarray:
    """A float64 array of zeros whose pages are written now. ``np.zeros`` maps fresh pages on
    first use, and a sum's first use is a read then a write: two page faults per page (the zero
    page, then a copy of it). Writing the zeros first makes it one (measured: 0.66 against
    1.65 ms per fresh 2 MB on the 2-core VM)."""
    return np.full(shape, 0.0)


def plane(image: np.ndarray, channel: str) -> np.ndarray:
    """The float64 analysis plane of ``image`` for ``channel`` ("Y", "R", "G" or "B")."""
    if channel == "Y":
        return luminance(image)
    return np.asarray(image)[..., "RGB".index(channel)].astype(np.float64)


def band_groups(n: int) -> list[tuple[int, int]]:
    """0-based half-open rank ranges ``[lo, hi)`` of the groups G1..G6 for ``n`` runs.

    ``c(p) = ceil(n * p)`` evaluated in double precision, exactly as the authors do (so that,
    e.g., ``30 * 0.1 = 3.0000000000000004`` gives ``c = 4``). Empty groups give ``lo == hi``.
    """
    cuts = [0] + [math.ceil(n * p) for p in BAND_EDGES] + [n]
    return [(cuts[i], cuts[i + 1]) for i in range(6)]


@dataclass
class MeanAccumulator:
    """Pass-1 state: the float64 sum of the decoded runs, for the mean image of ``shape``
    ``(H, W, C)``. With ``planar=True`` the runs come as channel planes ``(C, H, W)`` (as the
    analysis kernel decodes them) and the sum is kept so; :meth:`mean` is ``(H, W, C)`` either way."""

    shape: tuple[int, ...]
    count: int = 0
    total: np.ndarray | None = None
    planar: bool = False

    def _layout(self) -> tuple[int, ...]:
        return (self.shape[-1], *self.shape[:-1]) if self.planar else tuple(self.shape)

    def add_batch(self, runs) -> None:
        """Add runs given as channel planes (``planar=True``): a sequence of runs, each a
        sequence of float32 or float64 ``(H, W)`` planes, added in order (with the kernel, the
        sum is read and written once per call instead of once per run)."""
        if not runs:
            return
        if not self.planar:
            raise ValueError("MeanAccumulator.add_batch: needs planar=True")
        if self.total is None:
            self.total = _written_zeros(self._layout())
        kernel = native.kernel
        if kernel is not None and len(runs) <= 64:
            kernel.add_planes(self.total, runs)
        else:
            for planes in runs:
                for c, p in enumerate(planes):
                    np.add(self.total[c], p, out=self.total[c])
        self.count += len(runs)

    def merge(self, other: "MeanAccumulator") -> "MeanAccumulator":
        if other.total is not None:
            if self.total is None:
                self.total = np.zeros(self._layout(), dtype=np.float64)
            theirs = other.total
            if other.planar != self.planar:
                theirs = np.moveaxis(theirs, 0, -1) if other.planar else np.moveaxis(theirs, -1, 0)
            self.total += theirs
        self.count += other.count
        return self

    def mean(self) -> np.ndarray:
        """The mean image ``(H, W, C)``, float64, C-contiguous; made once until runs are added
        (the driver and the descriptor both ask for it; callers must not write into it)."""
        if not self.count:
            raise ValueError("MeanAccumulator.mean: no runs were added")
        cached = self.__dict__.get("_mean")
        if cached is not None and cached[0] == (self.count, id(self.total)):
            return cached[1]
        total = np.moveaxis(self.total, 0, -1) if self.planar else self.total
        mean = np.divide(total, self.count, out=np.empty(total.shape))  # one pass, into (H, W, C) order
        self.__dict__["_mean"] = ((self.count, id(self.total)), mean)
        return mean

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_mean", None)
        return state


@dataclass
class ErrorContext:
    """What every pass-2 update needs and which is the same for all runs: fixed per analysis.

    reference : float64 region plane of ``Y_ref``.
    relative : whether errors are divided by ``Y_ref + 0.001``.
    operator : the region's radial-average operator (not needed for :meth:`error` alone).
    """

    reference: np.ndarray
    relative: bool
    operator: SpectrumOperator | None = None
    inverse: np.ndarray | None = field(init=False, default=None)

    def __post_init__(self):
        if self.relative:
            self.inverse = 1.0 / (self.reference + RELATIVE_EPSILON)

    def weighted(self, c: np.ndarray) -> np.ndarray:
        """``w c``: ``c / (Y_ref + 0.001)`` for relative errors, else ``c`` itself."""
        return c if self.inverse is None else c * self.inverse

    def error(self, region: np.ndarray, spp: float, *, out: np.ndarray | None = None,
              difference: np.ndarray | None = None) -> np.ndarray:
        """``E_n / sqrt(tau)`` of METHOD.md 3.4 for one run's float64 region plane.

        ``(Y_n - Y_ref) sqrt(spp)``, divided by ``Y_ref + 0.001`` for relative errors; the caller
        multiplies by ``sqrt(tau)`` (or, as the accumulator does, its squares by ``tau``). ``out``
        and ``difference`` are optional buffers for the result and for ``Y_n - Y_ref``.
        """
        d = np.subtract(region, self.reference, out=difference)
        e = np.multiply(d, math.sqrt(spp), out=out)
        if self.inverse is not None:
            e *= self.inverse
        return e


def curve_bin(index: int) -> int:
    """The MSE-versus-N bin of run ``index`` (0-based, input order): bin ``b`` ends at the ``b``-th
    point of the grid 2, 3, 4, 6, 8, 11, 16, 23, 32, ... (``round(2**(j/2))``, a factor sqrt(2)
    apart, every k up to 4), so the curves cost about 2 log2(N) per-pixel sums, not N."""
    k = index + 1
    if k <= 2:
        return 0
    j = max(0, int(math.floor(2.0 * math.log2(k))) - 2)
    while _curve_point(j) < k:
        j += 1
    while j > 0 and _curve_point(j - 1) >= k:
        j -= 1
    return j


def _curve_point(j: int) -> int:
    """The j-th point of the grid of :func:`curve_bin` (j = 0: 2), strictly increasing."""
    return max(j + 2, int(round(2.0 ** ((j + 2) / 2.0))))


def _curve_values(sum_d: np.ndarray, q: float, k: int, shift_w: np.ndarray) -> tuple[float, float]:
    """The MSE-versus-N curves at ``k >= 2`` runs from their sums: ``sum_d = sum_n w (d_n - D)``,
    ``q = sum_n q_n`` and ``shift_w = w D``; (the proxy V_hat_k of METHOD.md section 4, the naive
    MSE of their mean against the reference)."""
    pixels = sum_d.size
    bias = shift_w + sum_d / k
    return ((q - float(np.vdot(sum_d, sum_d)) / k) / pixels / (k * (k - 1)), float(np.vdot(bias, bias)) / pixels)


def _curve_arrays(ks: Sequence[int], proxy: Sequence[float], naive: Sequence[float]) -> dict:
    """The curves' points as the descriptor's arrays."""
    return {"mse_vs_n_k": np.array(ks, dtype=np.float64), "mse_vs_n_proxy": np.array(proxy),
            "mse_vs_n_naive": np.array(naive)}


class CurveSums:
    """The MSE-versus-N curves of one pass whose chunks of runs are accumulated at once (the
    analysis's threads), made while the pass runs.

    :class:`ErrorAccumulator` keeps one shifted sum per curve bin (``sum_n w (d_n - D)`` over the
    bin's runs), 2 log2(N) planes per chunk until the chunks merge. Here each chunk hands a bin
    over (:meth:`ErrorAccumulator.add` with ``curve_sink``) as soon as it has taken all its runs
    of that bin, which it does early when it takes its runs bin by bin (:func:`batch_order` does),
    and the bins are added to one running sum in bin order, chunk by chunk, as they become
    complete; each point of the curves (:meth:`ErrorAccumulator._curves`'s formulas) is made then.
    A chunk therefore holds one or two bins at a time, and nothing is left to merge or to sum at
    the end: measured at 400 x 512^2 on 2 threads, peak RSS 219 against 265 MB (and flat in N) and
    the command 1.5 % faster with a reference (2.437 against 2.473 s, means of 12 in alternated
    order). The order of the additions is fixed, so the numbers do not depend on which chunk was
    faster. All chunks' accumulators must share their shift ``D``
    (:func:`lterror.analysis.kernel.common_shift`): their shifted sums then add as they are.

    ``chunks`` are the chunks' run indices; ``shift_w`` is ``w D``, the weighted shift.
    """

    def __init__(self, chunks: Sequence[Sequence[int]], shift_w: np.ndarray):
        self.expected = [Counter(curve_bin(i) for i in chunk) for chunk in chunks]
        self._chunk_of = {min(chunk): c for c, chunk in enumerate(chunks) if len(chunk)}  # chunks are disjoint
        #: bin -> the chunks that have runs in it
        self._owners: dict[int, list[int]] = {}
        for c, expected in enumerate(self.expected):
            for b in expected:
                self._owners.setdefault(b, []).append(c)
        self._bins = sorted(self._owners)
        self._next = 0  # position in _bins of the next bin to add
        self._handed: dict[int, dict[int, tuple]] = {}
        self._lock = threading.Lock()
        self._adding = False
        self.shift_w = shift_w
        #: the running sums: of w (d - D), of q and of the runs, over the bins added so far
        self.sum_d: np.ndarray | None = None
        self.q = 0.0
        self.count = 0
        self.last_bin: int | None = None
        self.points: tuple[list, list, list] = ([], [], [])  # k, proxy, naive

    def chunk(self, indices: Sequence[int]) -> "ChunkCurves":
        """The handle of the chunk whose runs are ``indices`` (one of the ``chunks`` given, in any order)."""
        return ChunkCurves(self, self._chunk_of[min(indices)])

    def hand_over(self, chunk: int, b: int, sum_d: np.ndarray | None, q: float, count: int) -> None:
        """Chunk ``chunk`` has taken all its runs of bin ``b`` (``count`` added, whose shifted sum and
        q are ``sum_d`` (None for none) and ``q``); add every bin that is complete now."""
        with self._lock:
            self._handed.setdefault(b, {})[chunk] = (sum_d, q, count)
            if self._adding:
                return  # the thread adding bins now takes this one too when its turn comes
            self._adding = True
        while True:
            with self._lock:
                ready = self._ready()
                if ready is None:
                    self._adding = False
                    return
            self._add_bin(*ready)

    def _ready(self):
        """The next bin and its chunks' parts, where all its chunks have handed it over (under the lock)."""
        if self._next >= len(self._bins):
            return None
        b = self._bins[self._next]
        handed = self._handed.get(b, {})
        if len(handed) < len(self._owners[b]):
            return None
        self._next += 1
        del self._handed[b]
        return b, [handed[c] for c in sorted(handed)]

    def _add_bin(self, b: int, parts: list[tuple]) -> None:
        added = 0
        for sum_d, q, count in parts:
            if sum_d is not None:
                if self.sum_d is None:
                    self.sum_d = sum_d  # its own plane, handed over: 0 + x is x
                else:
                    self.sum_d += sum_d
            self.q += q
            self.count += count
            added += count
        if not added:
            return  # a bin whose runs were all dropped (non-finite): no point, as without this object
        self.last_bin = b
        k = self.count
        if k < 2:
            return
        ks, proxy, naive = self.points
        p, m = _curve_values(self.sum_d, self.q, k, self.shift_w)
        ks.append(k)
        proxy.append(p)
        naive.append(m)

    def _require_complete(self) -> None:
        if self._next < len(self._bins) or self._adding:
            missing = self._bins[self._next:]
            raise RuntimeError(f"CurveSums: the curve bins {missing[:5]} were not handed over by all their chunks")

    def curves(self) -> dict:
        """The curves, as :meth:`ErrorAccumulator._curves` gives them (once every bin is added)."""
        self._require_complete()
        if self.sum_d is None:
            return {}
        return _curve_arrays(*self.points)


class ChunkCurves:
    """One chunk's side of a :class:`CurveSums`: which runs of each bin it has taken."""

    def __init__(self, sums: CurveSums, chunk: int):
        self.sums, self.chunk = sums, chunk
        self.expected = sums.expected[chunk]
        self.taken: Counter = Counter()
        self.handed: set[int] = set()

    def take(self, index: int) -> None:
        """Run ``index`` has been added, or dropped (non-finite)."""
        b = curve_bin(index)
        if b in self.handed or self.taken[b] >= self.expected[b]:
            raise ValueError(f"ChunkCurves: run {index} is not one of this chunk's runs still to come in bin {b}")
        self.taken[b] += 1

    def complete(self, pending: set[int] = frozenset()) -> list[int]:
        """The bins taken in full and not handed over yet, but those in ``pending`` (bins of runs
        still in the accumulator's batch)."""
        return sorted(b for b, n in self.taken.items()
                      if n == self.expected[b] and b not in self.handed and b not in pending)


@dataclass(frozen=True, kw_only=True, eq=False)
class EnsembleResult:
    """What :meth:`ErrorAccumulator.finalize` gives, with the descriptor's own field names.

    ``bias2`` (and ``bias2_ci95``, ``mse_vs_n_naive``) is meaningful only when the reference is not
    the mean of these runs; ``variance_combined`` is the variance part of the combined render's
    expected MSE (METHOD.md section 4); ``spectra`` holds each run's radial average (input order).
    """

    n: int
    mse: float
    mse_variance: float
    rmse: float
    rmse_std: float
    mse_per_run: np.ndarray
    sdpp: np.ndarray
    covariance: np.ndarray
    ese_mean: np.ndarray
    ese_bands: np.ndarray
    variance_combined: float
    bias2: float
    bias2_ci95: tuple[float, float] | None
    spectra: np.ndarray
    mse_vs_n_k: np.ndarray | None = None
    mse_vs_n_proxy: np.ndarray | None = None
    mse_vs_n_naive: np.ndarray | None = None
    #: where-in-the-image sums (issue 15, :mod:`lterror.maps`): ``mean_n E_n^4`` per pixel, the mean
    #: fftshifted 2D power spectrum, the tiles' mean radial spectra (None without tiles), and
    #: ``mean_n (Y_n - Y_ref)`` (times ``w``) with its standard error per pixel (None without groups,
    #: i.e. without a reference)
    moment4: np.ndarray | None = None
    spectrum_2d: np.ndarray | None = None
    tile_ese: np.ndarray | None = None
    bias_image: np.ndarray | None = None
    bias_se: np.ndarray | None = None


#: runs per batch of :class:`ErrorAccumulator` (two stacks of this many region planes per plane).
#: Each batch reads and writes the per-pixel sums once; each thread keeps its batch's stacks and,
#: for the mean image, its decoded runs. Measured at 400 x 512^2 on 2 threads (whole command,
#: fresh processes): 4 runs 2.25-2.33 s, 8 runs 2.38-2.41 s, 2 runs 2.29-2.33 s; the smaller
#: batch touches 30 MB less fresh memory, which costs more than the sums' extra traffic here
BATCH = 4


class _Batch:
    """The reused buffers of an :class:`ErrorAccumulator`'s pending batch."""

    def __init__(self, shape: tuple[int, int]):
        #: the fused kernel's layout or numpy's, fixed per batch. Kernel: squares holds w d and
        #: shifted w (d - D) (relative errors only), with a half spectrum per run. numpy: shifted
        #: holds d, then w (d - D); squares w d (relative), then (w d)^2; one spectrum, its power
        #: and the two rows of sums are reused
        self.native = native.kernel is not None
        half = (shape[0], shape[1] // 2 + 1)
        self.shifted = np.empty((BATCH, *shape))
        self.squares = np.empty((BATCH, *shape))
        if self.native:
            self.spectra = np.empty((BATCH, *half), dtype=np.complex128)
        else:
            self.sums = np.empty((2, *shape))
            self.spectrum = np.empty(half, dtype=np.complex128)
            self.power = np.empty(half)
        self.runs: list[tuple[int, float, float, float]] = []  # (index, spp, mu, q)


#: two-sided 95 % Student t quantiles for 1..9 degrees of freedom (the bias2 jackknife's groups - 1)
_T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}


@dataclass
class ErrorAccumulator:
    """Pass-2 state for one channel over a chunk of runs (``tau = 1``; see module docstring).

    Per pixel it holds ``sum_n e_n**2`` (for SDpp), ``sum_n e_n**2 (mu_n - K)`` with a shift ``K``
    (for the covariance image, shifted so the final subtraction does not cancel digits), and
    ``sum_n w (d_n - D)`` with ``d_n = Y_n - Y_ref``, ``w = 1 / (Y_ref + 0.001)`` for relative
    errors (else 1) and the first run's ``d`` as the per-pixel shift ``D`` (for the proxy expected
    MSE of the combined render: shifted data keep ``sum (d - dbar)**2`` exact to rounding even
    where a bias is 10**6 times the noise, where ``sum d**2 - (sum d)**2 / N`` loses every digit;
    ``d_n - D`` is exact there, Sterbenz). The squares enter that formula only through their mean
    over the pixels, so they are kept as one number per run, ``q_n = sum_pixels (w (d_n - D))**2``,
    summed per bias group and per curve bin: no per-pixel sum of squares at all. Per run it holds
    ``mu_n = mean(e_n**2)`` and the radial average of ``|FFT(e_n)|**2``, keyed by the run's index
    in the input order.

    Runs are taken in batches of :data:`BATCH`, so that the per-pixel sums are read and written
    once per batch instead of twice per run; the batch is folded in before any merge, pickle or
    result. With :mod:`lterror.native`'s kernel (the default where it is built): per run one pass
    makes the luminance, ``w d`` (into a row of a stack), its mean square and, for relative
    errors, ``w (d - D)`` and its square sum ``q_n``; its FFT goes into a row of a stack of
    spectra; per batch one pass over the spectra gives every run's radial average and the summed
    power, and one pass over the pixels adds the batch's squares, fourth powers and shifted
    differences (for absolute errors ``d - D`` and ``q_n`` are taken there from ``x`` and the
    shift) into every sum. With numpy (:meth:`_add_numpy`, :meth:`_flush_numpy`, the reference
    the kernel is tested against): per run ``w d`` (its FFT, radial average and mean square), its
    square and ``w (d - D)`` go into rows of two reused stacks; per batch, one matrix product adds
    the squares into both shifted sums (weights ``spp_n`` and ``spp_n (mu_n - K)``), and one more
    adds the shifted rows into their groups and bins (a 0/1 matrix of the batch's (group, bin)
    cells).
    """

    context: ErrorContext
    #: with a reference: runs are split into this many groups by index (index mod groups), whose
    #: shifted sums give the delete-a-group jackknife interval of bias2; 0 without one
    groups: int = 0
    #: keep the per-bin shifted sums from which the MSE-versus-N curves follow (the Y channel)
    curves: bool = False
    #: the local ESE's tiles (:class:`lterror.spectrum.TileSpectra`), or None
    tiles: object = None
    shift: float | None = None
    sum_e2: np.ndarray | None = None
    sum_e2_mu: np.ndarray | None = None
    shift_d: np.ndarray | None = None
    #: sum_n w (d_n - D), kept only without groups and curves (else the sum over a partition)
    sum_d: np.ndarray | None = None
    #: sum_n q_n over all runs
    sum_q: float = 0.0
    group_sum_d: np.ndarray | None = None
    group_q: np.ndarray | None = None
    group_count: np.ndarray | None = None
    bin_sum_d: dict[int, np.ndarray] = field(default_factory=dict)
    bin_q: dict[int, float] = field(default_factory=dict)
    bin_count: dict[int, int] = field(default_factory=dict)
    #: the curve points of bins before the first one in ``bin_sum_d`` (k, proxy, naive), where that
    #: one holds the sums of all runs up to its end (an accumulator restored from a descriptor's
    #: compact state, :meth:`compact_curves`); None otherwise
    curve_prefix: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    run_mse: dict[int, float] = field(default_factory=dict)
    run_spectrum: dict[int, np.ndarray] = field(default_factory=dict)
    #: issue 15: sum_n e_n^4 per pixel, sum_n |rfft2(e_n)|^2 (the half plane), the tiles' radial
    #: spectra, and with groups (a reference) sum_n (w (d_n - D))^2 per pixel for the bias map
    sum_e4: np.ndarray | None = None
    sum_power: np.ndarray | None = None
    sum_tiles: np.ndarray | None = None
    sum_dd: np.ndarray | None = None
    #: with ``curves``: this chunk's side of a :class:`CurveSums`, to which each curve bin goes
    #: once all the chunk's runs of it are in (None: the bins are kept until the end)
    curve_sink: "ChunkCurves | None" = None

    def _allocate(self):
        shape = self.context.reference.shape
        self.sum_e2 = _written_zeros(shape)
        self.sum_e4 = _written_zeros(shape)
        self.sum_power = _written_zeros((shape[0], shape[1] // 2 + 1))
        if self.tiles is not None:
            self.sum_tiles = np.zeros((self.tiles.tiles, self.tiles.tiles, self.tiles.operator.bins))
        if self.groups:
            self.sum_dd = _written_zeros(shape)
        self.sum_e2_mu = _written_zeros(shape)
        if not self.groups and not self.curves:  # else the total is the sum over a partition
            self.sum_d = _written_zeros(shape)
        if self.groups:
            # untouched groups cost no memory (zeros are mapped lazily): a thread that sees only
            # even indices touches only the even groups (each written with zeros before its first
            # sum, as _written_zeros does: one page fault per page, not two)
            self.group_sum_d = np.zeros((self.groups, *shape))
            self.group_q = np.zeros(self.groups)
            self.group_count = np.zeros(self.groups, dtype=np.int64)

    def _batch(self) -> "_Batch":
        # reused between runs: fresh 2 MB temporaries per run cost page faults, not arithmetic
        batch = self.__dict__.get("_pending")
        if batch is None:
            batch = self.__dict__["_pending"] = _Batch(self.context.reference.shape)
        return batch

    def __getstate__(self):
        if self.curve_sink is not None:
            raise TypeError("ErrorAccumulator: one with a curve_sink (the threads of one pass) cannot be pickled")
        self.flush()
        state = dict(self.__dict__)
        state.pop("_pending", None)
        return state

    def release_batch(self) -> None:
        """Fold the pending batch in and free its buffers (two stacks of :data:`BATCH` planes and
        their spectra, 24 MB at 512 x 512); a later :meth:`add` makes new ones."""
        self.flush()
        self.__dict__.pop("_pending", None)

    def add(self, index: int, region: np.ndarray, spp: float) -> None:
        """Accumulate run ``index`` given its float64 region plane and its sample budget.

        With ``x = w (Y_n - Y_ref)`` the error is ``e = sqrt(spp) x``, so ``e**2 = spp x**2`` and
        ``|FFT(e)|**2 = spp |FFT(x)|**2``: the scale enters as one factor where it is needed.
        """
        self.add_planes(index, (region,), (1.0,), spp)

    def add_planes(self, index: int, planes, weights, spp: float, *, origin: tuple[int, int] = (0, 0),
                   frame_sum: bool = False) -> float:
        """Accumulate run ``index`` given its channel planes: its plane is ``sum_c weights[c]
        planes[c]`` (float32 or float64 ``(H, W)`` planes; the luminance with
        :data:`LUMINANCE_WEIGHTS`), cropped to the reference's size at ``origin`` (top, left).

        Returns the sum of that plane over the region, or over the whole frame with
        ``frame_sum``; a run whose sum is not finite (a NaN or Inf pixel) is not added. With
        :mod:`lterror.native`'s kernel, the luminance, the error, its mean square, the shifted
        difference and its square are one pass over the pixels; else the numpy code of
        :meth:`_add_numpy`.
        """
        if self.sum_e2 is None:
            self._allocate()
        if index in self.run_mse:
            raise ValueError(f"ErrorAccumulator.add: run {index} counted twice")
        if self.curve_sink is not None:
            self.curve_sink.take(index)  # added or dropped, it is one of the bin's runs done
        batch = self._batch()
        if not batch.native:
            plane, total = _weighted_plane(planes, weights, origin, self.context.reference.shape, frame_sum)
            if math.isfinite(total):
                self._add_numpy(index, plane, spp)
            else:
                self._hand_over_bins()
            return total
        ctx = self.context
        row = len(batch.runs)
        # w d, and w (d - D) for relative errors. Absolute ones have x = d: the batch's pass takes
        # d - D (and its square sum q) from x and the shift, so this pass neither writes a stack
        # of s nor reads the shift, but for the first run, whose d becomes the shift
        x = batch.squares[row]
        relative = ctx.inverse is not None
        s = batch.shifted[row] if relative else None
        first = self.shift_d is None
        shift = np.empty_like(ctx.reference) if first else (self.shift_d if relative else None)
        height, width = planes[0].shape
        total, sum_x2, q = native.kernel.luminance_errors(
            planes, weights, height, width, origin[0], origin[1], ctx.reference, ctx.inverse, shift, first, x, s,
            frame_sum)
        if not math.isfinite(total):
            self._hand_over_bins()  # a dropped run may complete a bin
            return total
        if first:
            self.shift_d = shift
        mu = spp * sum_x2 / x.size
        self.run_mse[index] = mu
        if self.shift is None:
            self.shift = mu
        _rfft2(x, out=batch.spectra[row])  # its radial average is taken with the batch's
        if self.tiles is not None:
            self.sum_tiles += spp * self.tiles.radial_averages(x)
        batch.runs.append((index, spp, mu, q))  # absolute errors: q is the batch pass's
        if len(batch.runs) == BATCH:
            self.flush()
        return total

    def _add_numpy(self, index: int, region: np.ndarray, spp: float) -> None:
        """:meth:`add` in numpy operations (the reference for the fused kernel)."""
        ctx = self.context
        batch = self._batch()
        row = len(batch.runs)
        d, sq = batch.shifted[row], batch.squares[row]
        np.subtract(region, ctx.reference, out=d)
        if ctx.inverse is not None:
            x = np.multiply(d, ctx.inverse, out=sq)
        else:
            x = d
        spectrum = _rfft2(x, out=batch.spectrum)
        self.run_spectrum[index] = ctx.operator.radial_power(spectrum, scale=spp, sum_power=self.sum_power,
                                                             power=batch.power)
        if self.tiles is not None:
            self.sum_tiles += spp * self.tiles.radial_averages(x)
        np.multiply(x, x, out=sq)
        mu = spp * float(sq.sum()) / sq.size
        self.run_mse[index] = mu
        if self.shift is None:
            self.shift = mu
        if self.shift_d is None:
            self.shift_d = d.copy()
        d -= self.shift_d
        if ctx.inverse is not None:
            d *= ctx.inverse
        flat = d.reshape(-1)
        batch.runs.append((index, spp, mu, float(np.dot(flat, flat))))  # q_n, while d is in cache
        if len(batch.runs) == BATCH:
            self.flush()

    def _cells(self, batch: "_Batch") -> dict[tuple[int, int], list[int]]:
        """The batch's rows by (bias group, curve bin) cell (-1: none)."""
        cells: dict[tuple[int, int], list[int]] = {}
        for row, (index, *_) in enumerate(batch.runs):
            cell = (index % self.groups if self.groups else -1, curve_bin(index) if self.curves else -1)
            cells.setdefault(cell, []).append(row)
        return cells

    def flush(self) -> None:
        """Fold the pending batch into the sums (see the class docstring); with a ``curve_sink``,
        hand over the curve bins that are complete then."""
        batch = self.__dict__.get("_pending")
        if batch is not None and batch.runs:
            if batch.native:
                self._flush_native(batch)
            else:
                self._flush_numpy(batch)
        self._hand_over_bins()

    def _hand_over_bins(self) -> None:
        """Give the curve bins whose runs are all done (and none still in the batch) to the
        :class:`CurveSums` (with a ``curve_sink``; else nothing)."""
        sink = self.curve_sink
        if sink is None:
            return
        batch = self.__dict__.get("_pending")
        pending = {curve_bin(index) for index, *_ in batch.runs} if batch is not None else set()
        for b in sink.complete(pending):
            sink.handed.add(b)
            sink.sums.hand_over(sink.chunk, b, self.bin_sum_d.pop(b, None), self.bin_q.pop(b, 0.0),
                                self.bin_count.pop(b, 0))

    def _flush_native(self, batch: "_Batch") -> None:
        """:meth:`flush` with :mod:`lterror.native`'s kernel."""
        k = len(batch.runs)
        spp = [spp for _, spp, _, _ in batch.runs]
        coef = [spp * (mu - self.shift) for _, spp, mu, _ in batch.runs]
        spectra = self.context.operator.radial_powers(batch.spectra[:k], spp, sum_power=self.sum_power)
        for row, (index, *_) in enumerate(batch.runs):
            self.run_spectrum[index] = spectra[row]
        cells = self._cells(batch)
        targets = []
        for (g, b) in cells:
            into = []
            if self.sum_d is not None:
                into.append(self.sum_d)
            if g >= 0:
                if not self.group_count[g]:  # its pages written before the kernel's first read
                    self.group_sum_d[g].fill(0.0)
                into.append(self.group_sum_d[g])
            if b >= 0:
                if b not in self.bin_sum_d:
                    self.bin_sum_d[b], self.bin_q[b], self.bin_count[b] = _written_zeros(self.shift_d.shape), 0.0, 0
                into.append(self.bin_sum_d[b])
            targets.append(into)
        absolute = self.context.inverse is None
        qs = native.kernel.accumulate_errors(
            list(batch.squares[:k]), None if absolute else list(batch.shifted[:k]), self.shift_d, spp, coef,
            self.sum_e2, self.sum_e2_mu, self.sum_e4, self.sum_dd, list(cells.values()), targets, absolute)
        q = list(qs) if absolute else [q for *_, q in batch.runs]
        self.sum_q += math.fsum(q)
        for (g, b), rows in cells.items():
            q_cell = math.fsum(q[r] for r in rows)
            if g >= 0:
                self.group_q[g] += q_cell
                self.group_count[g] += len(rows)
            if b >= 0:
                self.bin_q[b] += q_cell
                self.bin_count[b] += len(rows)
        batch.runs.clear()

    def _flush_numpy(self, batch: "_Batch") -> None:
        """:meth:`flush` in numpy matrix products (the reference for the fused kernel)."""
        k = len(batch.runs)
        pixels = batch.squares[0].size
        squares = batch.squares[:k].reshape(k, pixels)
        shifted = batch.shifted[:k].reshape(k, pixels)
        weights = np.array([[spp for _, spp, _, _ in batch.runs],
                            [spp * (mu - self.shift) for _, spp, mu, _ in batch.runs]])
        both = batch.sums.reshape(2, pixels)
        np.matmul(weights, squares, out=both)
        self.sum_e2 += batch.sums[0]
        self.sum_e2_mu += batch.sums[1]
        self._flush_where(squares, shifted, weights[0], both[0])
        q = np.array([q for *_, q in batch.runs])
        self.sum_q += float(q.sum())
        cells = self._cells(batch)
        if len(cells) == 1 and k == 1:
            cell_sums = shifted
        else:
            member = np.zeros((len(cells), k))
            for c, rows in enumerate(cells.values()):
                member[c, rows] = 1.0
            # the squares are folded in: their stack holds the cells' sums now
            cell_sums = np.matmul(member, shifted, out=squares[:len(cells)])
        for (g, b), rows, total in zip(cells, cells.values(), cell_sums):
            total = total.reshape(self.shift_d.shape)
            q_cell = float(q[rows].sum())
            if self.sum_d is not None:
                self.sum_d += total
            if g >= 0:
                self.group_sum_d[g] += total
                self.group_q[g] += q_cell
                self.group_count[g] += len(rows)
            if b >= 0:
                if b not in self.bin_sum_d:
                    self.bin_sum_d[b], self.bin_q[b], self.bin_count[b] = total.copy(), q_cell, len(rows)
                else:
                    self.bin_sum_d[b] += total
                    self.bin_q[b] += q_cell
                    self.bin_count[b] += len(rows)
        batch.runs.clear()

    def _flush_where(self, squares: np.ndarray, shifted: np.ndarray, spp: np.ndarray, row: np.ndarray) -> None:
        """Issue 15's per-batch sums, after the squares ``x_n^2`` are folded in (their stack and the
        sums' ``row`` are free then): ``sum_n spp_n^2 x_n^4`` (``e^4``) and, with groups,
        ``sum_n (w (d_n - D))^2`` of the shifted rows, each one matrix product over the stack."""
        np.square(squares, out=squares)
        np.matmul(spp * spp, squares, out=row)
        self.sum_e4 += row.reshape(self.sum_e4.shape)
        if self.sum_dd is not None:
            np.square(shifted, out=squares)
            np.matmul(np.ones(len(spp)), squares, out=row)
            self.sum_dd += row.reshape(self.sum_dd.shape)

    def merge(self, other: "ErrorAccumulator") -> "ErrorAccumulator":
        self.flush()
        other.flush()
        if other.sum_e2 is None:
            return self
        if self.sum_e2 is None:
            self._allocate()
            self.shift = other.shift
            self.shift_d = other.shift_d.copy()
        overlap = self.run_mse.keys() & other.run_mse.keys()
        if overlap:
            raise ValueError(f"ErrorAccumulator.merge: runs {sorted(overlap)[:5]} counted twice")
        if self.curve_sink is None:
            self.curve_sink = other.curve_sink
        elif other.curve_sink is not None and other.curve_sink.sums is not self.curve_sink.sums:
            raise ValueError("ErrorAccumulator.merge: the accumulators hand their curve bins to different CurveSums")
        if other.shift == self.shift and (other.shift_d is self.shift_d or np.array_equal(other.shift_d, self.shift_d)):
            self._merge_same_shift(other)  # chunks given one shift (the threads of a pass): plain sums
            return self
        if self.curve_sink is not None:
            raise ValueError("ErrorAccumulator.merge: accumulators with a curve_sink must share their shift")
        # re-express the other's shifted sum with this shift: x (mu - K1) = x (mu - K2) + (K2 - K1) x
        self.sum_e2_mu += other.sum_e2_mu + (other.shift - self.shift) * other.sum_e2
        self.sum_e2 += other.sum_e2
        self.sum_e4 += other.sum_e4
        self.sum_power += other.sum_power
        if self.sum_tiles is not None:
            self.sum_tiles += other.sum_tiles
        # the same for the shifted d: with c = w (D2 - D1), sum w (d - D1) = sum w (d - D2) + n c
        # and sum (w (d - D1))^2 = sum (w (d - D2))^2 + 2 <c, sum w (d - D2)> + n <c, c>
        c = self.context.weighted(other.shift_d - self.shift_d)
        cc = float(np.vdot(c, c))

        def moved(sum_d, q, count):
            return sum_d + count * c, q + 2.0 * float(np.vdot(c, sum_d)) + count * cc

        n_other = len(other.run_mse)
        other_d = other.total_d()
        if self.sum_dd is not None:  # per pixel: sum (w (d - D1))^2 = sum (w (d - D2))^2 + 2 c sum w (d - D2) + n c^2
            self.sum_dd += other.sum_dd + 2.0 * c * other_d + n_other * c * c
        self.sum_q += other.sum_q + 2.0 * float(np.vdot(c, other_d)) + n_other * cc
        del other_d
        if self.sum_d is not None:
            self.sum_d += other.sum_d + n_other * c
        if self.groups:
            for g in np.flatnonzero(other.group_count):
                moved_d, moved_q = moved(other.group_sum_d[g], other.group_q[g], int(other.group_count[g]))
                self.group_sum_d[g] += moved_d
                self.group_q[g] += moved_q
            self.group_count += other.group_count
        self._merge_bins_and_runs(other, moved)
        return self

    def _merge_same_shift(self, other: "ErrorAccumulator") -> None:
        """:meth:`merge` where both have the same shifts ``K`` and ``D``: every sum adds as it is."""
        for name in ("sum_e2_mu", "sum_e2", "sum_e4", "sum_power", "sum_tiles", "sum_dd", "sum_d"):
            mine = getattr(self, name)
            if mine is not None:
                mine += getattr(other, name)
        self.sum_q += other.sum_q
        if self.groups:
            for g in np.flatnonzero(other.group_count):
                if self.group_count[g]:
                    self.group_sum_d[g] += other.group_sum_d[g]
                else:  # a group only the other chunk has (one thread's stripe holds half the groups)
                    self.group_sum_d[g] = other.group_sum_d[g]
                self.group_q[g] += other.group_q[g]
            self.group_count += other.group_count
        self._merge_bins_and_runs(other)

    def _merge_bins_and_runs(self, other: "ErrorAccumulator", moved=None) -> None:
        """The end of :meth:`merge`: the other's curve bins (through ``moved``, the shift's
        correction, where the shifts differ), its curve prefix and its runs' MSEs and spectra."""
        for b, other_d in other.bin_sum_d.items():
            count = other.bin_count[b]
            d, q = (other_d, other.bin_q[b]) if moved is None else moved(other_d, other.bin_q[b], count)
            if b in self.bin_sum_d:
                self.bin_sum_d[b] += d
                self.bin_q[b] += q
                self.bin_count[b] += count
            else:
                self.bin_sum_d[b], self.bin_q[b], self.bin_count[b] = d, q, count
        if other.curve_prefix is not None:
            if self.curve_prefix is not None:
                raise ValueError("ErrorAccumulator.merge: both accumulators hold a grown ensemble's curve prefix")
            self.curve_prefix = other.curve_prefix
        self.run_mse.update(other.run_mse)
        self.run_spectrum.update(other.run_spectrum)

    def finalize(self, tau: float) -> "EnsembleResult":
        """The descriptor's arrays and scalars for the accumulated runs (:class:`EnsembleResult`)."""
        self.flush()
        order = sorted(self.run_mse)
        n = len(order)
        if n < 2:
            raise ValueError("ErrorAccumulator.finalize: at least 2 runs are needed")
        m = tau * np.array([self.run_mse[i] for i in order])
        spectra = tau * np.stack([self.run_spectrum[i] for i in order])
        mse = float(m.mean())
        v = self.sum_e2 * (tau / n)
        # C = 1/(N-1) sum_n x_n (y_n - mean y), x = E_n^2, y = m_n; from the shifted sum
        cov = (self.sum_e2_mu - (mse / tau - self.shift) * self.sum_e2) * (tau * tau / (n - 1))
        ranks = np.argsort(m, kind="stable")
        bands = np.full((6, spectra.shape[1]), np.nan)
        for g, (lo, hi) in enumerate(band_groups(n)):
            if hi > lo:
                bands[g] = spectra[ranks[lo:hi]].mean(axis=0)
        # proxy E(MSE) of the combined render (METHOD.md 4), in image units
        sum_d = self.total_d()  # a sum over the groups or bins: made once for all that need it
        var_combined, bias2 = self._combined(sum_d, self.sum_q, n)
        return EnsembleResult(
            n=n, mse=mse, mse_variance=float(m.var(ddof=1)), rmse=math.sqrt(mse),
            rmse_std=float(np.sqrt(m).std(ddof=1)), mse_per_run=m, sdpp=np.sqrt(v), covariance=cov,
            ese_mean=spectra.mean(axis=0), ese_bands=bands, variance_combined=var_combined, bias2=bias2,
            bias2_ci95=self._bias2_interval(sum_d), spectra=spectra, **self._curves(), **self._where(tau, n, sum_d))

    def _where(self, tau: float, n: int, sum_d: np.ndarray) -> dict:
        """The where-in-the-image results of :class:`EnsembleResult` (issue 15), ``tau`` applied:
        ``w (Ybar - Y_ref) = w D + sum_n w (d_n - D) / n`` and its standard error
        ``sqrt((sum_n (w (d_n - D))^2 - (sum_n w (d_n - D))^2 / n) / (n (n - 1)))`` per pixel, with
        ``sum_d`` the sum of :meth:`total_d`."""
        from lterror.spectrum import full_plane

        h, w = self.sum_e2.shape
        se = None
        if self.sum_dd is not None:
            se = np.sqrt(np.maximum(self.sum_dd - sum_d * sum_d / n, 0.0) / (n * (n - 1)))
        return {"moment4": self.sum_e4 * (tau * tau / n), "spectrum_2d": full_plane(self.sum_power * (tau / n), h, w),
                "tile_ese": None if self.sum_tiles is None else self.sum_tiles * (tau / n),
                "bias_image": self.context.weighted(self.shift_d) + sum_d / n, "bias_se": se}

    def _curves(self) -> dict:
        """The MSE-versus-N curves in input order, at the ends of the curve bins (and at N).

        ``mse_vs_n_k`` (runs averaged), ``mse_vs_n_proxy`` (the variance part V_hat_k of the
        first k runs, METHOD.md section 4) and ``mse_vs_n_naive`` (the MSE of their mean against
        the reference; meaningful only when the reference is not the mean of these runs).
        """
        if self.curves and self.curve_sink is not None:
            if self.bin_sum_d:
                raise RuntimeError("ErrorAccumulator: curve bins were kept that belong to its CurveSums")
            return self.curve_sink.sums.curves()
        if not self.curves or not self.bin_sum_d:
            return {}
        shift = self.context.weighted(self.shift_d)
        s1 = np.zeros_like(self.shift_d)
        q, k = 0.0, 0
        ks, proxy, naive = ([list(a) for a in self.curve_prefix] if self.curve_prefix is not None
                            else ([], [], []))
        for b in sorted(self.bin_sum_d):
            s1 += self.bin_sum_d[b]
            q += self.bin_q[b]
            k += self.bin_count[b]
            if k < 2:
                continue
            p, m = _curve_values(s1, q, k, shift)
            ks.append(k)
            proxy.append(p)
            naive.append(m)
        return _curve_arrays(ks, proxy, naive)

    def compact_curves(self, curves: dict | None = None) -> tuple[int, np.ndarray, float, int,
                                                                   tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The curve sums in the form a descriptor keeps them: the last bin, the sums of all runs
        up to its end (one plane, its q and count) and the points of the bins before it (which
        no run added later can change: a grown ensemble's runs come after these). Bins of 2
        log2(N) planes become one. ``curves``: this accumulator's curves where they were made
        already (:meth:`finalize`'s ``mse_vs_n_*``; they do not depend on tau)."""
        self.flush()
        if self.curve_sink is not None:
            sums = self.curve_sink.sums
            curves = sums.curves() if curves is None else curves
            prefix = tuple(np.asarray(curves[key][:-1]) for key in ("mse_vs_n_k", "mse_vs_n_proxy", "mse_vs_n_naive"))
            return sums.last_bin, sums.sum_d, sums.q, sums.count, prefix
        bins = sorted(self.bin_sum_d)
        total = np.zeros_like(self.shift_d)
        for b in bins:
            total += self.bin_sum_d[b]
        if curves is None:
            curves = self._curves()
        # one point per bin with 2 or more runs up to its end: the last point is the last bin's
        prefix = tuple(np.asarray(curves[key][:-1]) for key in ("mse_vs_n_k", "mse_vs_n_proxy", "mse_vs_n_naive"))
        return (bins[-1], total, math.fsum(self.bin_q[b] for b in bins), sum(self.bin_count[b] for b in bins),
                prefix)

    @property
    def has_curve_sums(self) -> bool:
        """Whether there are MSE-versus-N sums (bins kept here, or handed to a :class:`CurveSums`)."""
        if self.curve_sink is not None:
            return self.curve_sink.sums.sum_d is not None
        return bool(self.bin_sum_d)

    def total_d(self) -> np.ndarray:
        """``sum_n w (d_n - D)`` over all runs: kept as such, or (so that a run costs one array
        addition per partition, not two) the sum over the bias groups or the curve bins; with a
        ``curve_sink``, the :class:`CurveSums`' running sum, once this accumulator holds all the
        runs the curves have (the merged one). The caller must not write into it."""
        self.flush()
        if self.sum_d is not None:
            return self.sum_d
        if self.curve_sink is not None:
            sums = self.curve_sink.sums
            sums.curves()  # raises unless every bin is in
            if sums.count != len(self.run_mse):
                raise RuntimeError(f"ErrorAccumulator.total_d: {len(self.run_mse)} runs here, {sums.count} in the "
                                   "curves; merge the pass's chunks first")
            return sums.sum_d
        if self.groups:
            return self.group_sum_d.sum(axis=0)
        return sum(self.bin_sum_d.values())

    def _combined(self, sum_d: np.ndarray, sum_q: float, n: int) -> tuple[float, float]:
        """(V_hat, bias2) of METHOD.md section 4 from the shifted sums of ``n`` runs' ``w d``:
        ``mean_pixels sum_n (w (d_n - dbar))^2 = (sum_n q_n - |sum_n w (d_n - D)|^2 / n) / pixels``
        and ``w (Ybar - Y_ref) = w D + sum_n w (d_n - D) / n``."""
        pixels = sum_d.size
        spread = (sum_q - float(np.vdot(sum_d, sum_d)) / n) / pixels
        bias = self.context.weighted(self.shift_d) + sum_d / n
        var_combined = spread / (n * (n - 1))
        return var_combined, float(np.vdot(bias, bias)) / pixels - var_combined

    def _bias2_interval(self, sum_d: np.ndarray) -> tuple[float, float] | None:
        """95 % interval of bias2: delete-a-group jackknife over the non-empty groups (Student t
        with groups - 1 degrees of freedom) given :meth:`total_d`'s ``sum_d``; None without groups
        or when a group's removal would leave fewer than two runs."""
        if not self.groups or self.group_count is None:
            return None
        n = int(self.group_count.sum())
        used = [g for g in range(self.groups) if self.group_count[g] > 0]
        if len(used) < 2 or any(n - self.group_count[g] < 2 for g in used):
            return None
        theta = np.array([self._combined(sum_d - self.group_sum_d[g], self.sum_q - float(self.group_q[g]),
                                         n - int(self.group_count[g]))[1] for g in used])
        k = len(used)
        se = math.sqrt((k - 1) / k * float(np.sum((theta - theta.mean()) ** 2)))
        estimate = self._combined(sum_d, self.sum_q, n)[1]
        half = _T975[k - 1] * se
        return estimate - half, estimate + half
