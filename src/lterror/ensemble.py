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
from dataclasses import dataclass, field

import numpy as np

from lterror.spectrum import SpectrumOperator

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
    """Pass-1 state: the float64 sum of the decoded runs, for the mean image."""

    shape: tuple[int, ...]
    count: int = 0
    total: np.ndarray | None = None

    def add(self, image: np.ndarray) -> None:
        if self.total is None:
            self.total = np.zeros(self.shape, dtype=np.float64)
        np.add(self.total, image, out=self.total)
        self.count += 1

    def merge(self, other: "MeanAccumulator") -> "MeanAccumulator":
        if other.total is not None:
            if self.total is None:
                self.total = np.zeros(self.shape, dtype=np.float64)
            self.total += other.total
        self.count += other.count
        return self

    def mean(self) -> np.ndarray:
        if not self.count:
            raise ValueError("MeanAccumulator.mean: no runs were added")
        return self.total / self.count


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


#: two-sided 95 % Student t quantiles for 1..9 degrees of freedom (the bias2 jackknife's groups - 1)
_T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}


@dataclass
class ErrorAccumulator:
    """Pass-2 state for one channel over a chunk of runs (``tau = 1``; see module docstring).

    Per pixel it holds ``sum_n e_n**2`` (for SDpp), ``sum_n e_n**2 (mu_n - K)`` with a shift ``K``
    (for the covariance image, shifted so the final subtraction does not cancel digits), and
    ``sum_n (d_n - D)`` with ``d_n = Y_n - Y_ref`` and the first run's ``d`` as the per-pixel shift
    ``D`` (for the proxy expected MSE of the combined render: shifted data keep
    ``sum (d - dbar)**2`` exact to rounding even where a bias is 10**6 times the noise, where
    ``sum d**2 - (sum d)**2 / N`` loses every digit; ``d_n - D`` is exact there, Sterbenz). The
    squares enter that formula only through their mean over the pixels, so they are kept as one
    number per run, ``q_n = sum_pixels (w (d_n - D))**2`` (``w = 1 / (Y_ref + 0.001)`` for relative
    errors, else 1), summed per bias group and per curve bin: no per-pixel sum of squares at all.
    Per run it holds ``mu_n = mean(e_n**2)`` and the radial average of ``|FFT(e_n)|**2``, keyed by
    the run's index in the input order.

    One run's update reads its plane once and makes about ten passes over region-sized arrays
    in three reused buffers (no fresh temporaries, so no page faults): ``d``, ``x = w d`` (relative
    only), ``x**2``, the two shifted sums, ``d - D`` and its group, bin and square.
    """

    context: ErrorContext
    #: with a reference: runs are split into this many groups by index (index mod groups), whose
    #: shifted sums give the delete-a-group jackknife interval of bias2; 0 without one
    groups: int = 0
    #: keep the per-bin shifted sums from which the MSE-versus-N curves follow (the Y channel)
    curves: bool = False
    shift: float | None = None
    sum_e2: np.ndarray | None = None
    sum_e2_mu: np.ndarray | None = None
    shift_d: np.ndarray | None = None
    #: sum_n (d_n - D), kept only without groups and curves (else the sum over a partition)
    sum_d: np.ndarray | None = None
    #: sum_n q_n over all runs
    sum_q: float = 0.0
    group_sum_d: np.ndarray | None = None
    group_q: np.ndarray | None = None
    group_count: np.ndarray | None = None
    bin_sum_d: dict[int, np.ndarray] = field(default_factory=dict)
    bin_q: dict[int, float] = field(default_factory=dict)
    bin_count: dict[int, int] = field(default_factory=dict)
    run_mse: dict[int, float] = field(default_factory=dict)
    run_spectrum: dict[int, np.ndarray] = field(default_factory=dict)

    def _allocate(self):
        shape = self.context.reference.shape
        self.sum_e2 = np.zeros(shape)
        self.sum_e2_mu = np.zeros(shape)
        if not self.groups and not self.curves:  # else the total is the sum over a partition
            self.sum_d = np.zeros(shape)
        if self.groups:
            # untouched groups cost no memory (zeros are mapped lazily): a thread that sees only
            # even indices touches only the even groups
            self.group_sum_d = np.zeros((self.groups, *shape))
            self.group_q = np.zeros(self.groups)
            self.group_count = np.zeros(self.groups, dtype=np.int64)

    def _scratch(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # reused between runs: fresh 2 MB temporaries per run cost page faults, not arithmetic
        scratch = self.__dict__.get("_scratch_buffers")
        if scratch is None:
            shape = self.context.reference.shape
            scratch = self.__dict__["_scratch_buffers"] = (
                np.empty(shape), np.empty(shape), np.empty(shape),
                np.empty((shape[0], shape[1] // 2 + 1), dtype=np.complex128))
        return scratch

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_scratch_buffers", None)
        return state

    def add(self, index: int, region: np.ndarray, spp: float) -> None:
        """Accumulate run ``index`` given its float64 region plane and its sample budget.

        With ``x = w (Y_n - Y_ref)`` the error is ``e = sqrt(spp) x``, so ``e**2 = spp x**2`` and
        ``|FFT(e)|**2 = spp |FFT(x)|**2``: the scale enters as one factor where it is needed.
        """
        ctx = self.context
        if self.sum_e2 is None:
            self._allocate()
        d, x, sq, spectrum = self._scratch()
        np.subtract(region, ctx.reference, out=d)
        if ctx.inverse is not None:
            np.multiply(d, ctx.inverse, out=x)
        else:
            x = d
        self.run_spectrum[index] = ctx.operator.radial_average(x, out=spectrum, scale=spp)
        np.multiply(x, x, out=sq)
        mu = spp * float(sq.sum()) / sq.size
        self.run_mse[index] = mu
        if self.shift is None:
            self.shift = mu
        sq *= spp  # e**2
        self.sum_e2 += sq
        sq *= mu - self.shift
        self.sum_e2_mu += sq
        if self.shift_d is None:
            self.shift_d = d.copy()
        d -= self.shift_d  # d - D; x (relative) is done with
        if ctx.inverse is not None:
            wd = np.multiply(d, ctx.inverse, out=sq).ravel()
        else:
            wd = d.ravel()
        q = float(np.dot(wd, wd))
        self.sum_q += q
        if self.sum_d is not None:
            self.sum_d += d
        if self.groups:
            g = index % self.groups
            self.group_sum_d[g] += d
            self.group_q[g] += q
            self.group_count[g] += 1
        if self.curves:
            b = curve_bin(index)
            if b not in self.bin_sum_d:
                self.bin_sum_d[b], self.bin_q[b], self.bin_count[b] = np.zeros_like(d), 0.0, 0
            self.bin_sum_d[b] += d
            self.bin_q[b] += q
            self.bin_count[b] += 1

    def _weighted(self, a: np.ndarray, b: np.ndarray) -> float:
        """``sum_pixels w**2 a b``, the inner product the q_n live in."""
        inv = self.context.inverse
        if inv is None:
            return float(np.vdot(a, b))
        return float(np.vdot(a * inv, b * inv))

    def merge(self, other: "ErrorAccumulator") -> "ErrorAccumulator":
        if other.sum_e2 is None:
            return self
        if self.sum_e2 is None:
            self._allocate()
            self.shift = other.shift
            self.shift_d = other.shift_d.copy()
        overlap = self.run_mse.keys() & other.run_mse.keys()
        if overlap:
            raise ValueError(f"ErrorAccumulator.merge: runs {sorted(overlap)[:5]} counted twice")
        # re-express the other's shifted sum with this shift: x (mu - K1) = x (mu - K2) + (K2 - K1) x
        self.sum_e2_mu += other.sum_e2_mu + (other.shift - self.shift) * other.sum_e2
        self.sum_e2 += other.sum_e2
        # the same for the shifted d: with c = D2 - D1, sum (d - D1) = sum (d - D2) + n c and
        # sum w^2 (d - D1)^2 = sum w^2 (d - D2)^2 + 2 <c, sum (d - D2)> + n <c, c>
        c = other.shift_d - self.shift_d
        cc = self._weighted(c, c)

        def moved(sum_d, q, count):
            return sum_d + count * c, q + 2.0 * self._weighted(c, sum_d) + count * cc

        n_other = len(other.run_mse)
        self.sum_q += other.sum_q + 2.0 * self._weighted(c, other._total_d()) + n_other * cc
        if self.sum_d is not None:
            self.sum_d += other.sum_d + n_other * c
        if self.groups:
            for g in np.flatnonzero(other.group_count):
                moved_d, moved_q = moved(other.group_sum_d[g], other.group_q[g], int(other.group_count[g]))
                self.group_sum_d[g] += moved_d
                self.group_q[g] += moved_q
            self.group_count += other.group_count
        for b, other_d in other.bin_sum_d.items():
            moved_d, moved_q = moved(other_d, other.bin_q[b], other.bin_count[b])
            if b in self.bin_sum_d:
                self.bin_sum_d[b] += moved_d
                self.bin_q[b] += moved_q
                self.bin_count[b] += other.bin_count[b]
            else:
                self.bin_sum_d[b], self.bin_q[b], self.bin_count[b] = moved_d, moved_q, other.bin_count[b]
        self.run_mse.update(other.run_mse)
        self.run_spectrum.update(other.run_spectrum)
        return self

    def finalize(self, tau: float) -> "EnsembleResult":
        """The descriptor's arrays and scalars for the accumulated runs (:class:`EnsembleResult`)."""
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
        var_combined, bias2 = self._combined(self._total_d(), self.sum_q, n)
        return EnsembleResult(
            n=n, mse=mse, mse_variance=float(m.var(ddof=1)), rmse=math.sqrt(mse),
            rmse_std=float(np.sqrt(m).std(ddof=1)), mse_per_run=m, sdpp=np.sqrt(v), covariance=cov,
            ese_mean=spectra.mean(axis=0), ese_bands=bands, variance_combined=var_combined, bias2=bias2,
            bias2_ci95=self._bias2_interval(), spectra=spectra, **self._curves())

    def _curves(self) -> dict:
        """The MSE-versus-N curves in input order, at the ends of the curve bins (and at N).

        ``mse_vs_n_k`` (runs averaged), ``mse_vs_n_proxy`` (the variance part V_hat_k of the
        first k runs, METHOD.md section 4) and ``mse_vs_n_naive`` (the MSE of their mean against
        the reference; meaningful only when the reference is not the mean of these runs).
        """
        if not self.curves or not self.bin_sum_d:
            return {}
        inv2 = None if self.context.inverse is None else self.context.inverse * self.context.inverse
        pixels = self.shift_d.size
        s1 = np.zeros_like(self.shift_d)
        q, k = 0.0, 0
        ks, proxy, naive = [], [], []
        for b in sorted(self.bin_sum_d):
            s1 += self.bin_sum_d[b]
            q += self.bin_q[b]
            k += self.bin_count[b]
            if k < 2:
                continue
            bias = self.shift_d + s1 / k
            bias *= bias
            if inv2 is not None:
                bias *= inv2
            ks.append(k)
            proxy.append((q - self._weighted(s1, s1) / k) / pixels / (k * (k - 1)))
            naive.append(float(bias.mean()))
        return {"mse_vs_n_k": np.array(ks, dtype=np.float64), "mse_vs_n_proxy": np.array(proxy),
                "mse_vs_n_naive": np.array(naive)}

    def _total_d(self) -> np.ndarray:
        """``sum_n (d_n - D)`` over all runs: kept as such, or (so that a run costs one array
        addition per partition, not two) the sum over the bias groups or the curve bins."""
        if self.sum_d is not None:
            return self.sum_d
        if self.groups:
            return self.group_sum_d.sum(axis=0)
        return sum(self.bin_sum_d.values())

    def _combined(self, sum_d: np.ndarray, sum_q: float, n: int) -> tuple[float, float]:
        """(V_hat, bias2) of METHOD.md section 4 from the shifted sums of ``n`` runs' ``d``:
        ``mean_pixels w^2 sum_n (d_n - dbar)^2 = (sum_n q_n - <sum_d, sum_d>_w / n) / pixels``."""
        spread = (sum_q - self._weighted(sum_d, sum_d) / n) / sum_d.size
        bias = self.shift_d + sum_d / n  # Ybar - Y_ref
        bias *= bias
        if self.context.inverse is not None:
            bias *= self.context.inverse
            bias *= self.context.inverse
        var_combined = spread / (n * (n - 1))
        return var_combined, float(bias.mean()) - var_combined

    def _bias2_interval(self) -> tuple[float, float] | None:
        """95 % interval of bias2: delete-a-group jackknife over the non-empty groups (Student t
        with groups - 1 degrees of freedom); None without groups or when a group's removal would
        leave fewer than two runs."""
        if not self.groups or self.group_count is None:
            return None
        n = int(self.group_count.sum())
        used = [g for g in range(self.groups) if self.group_count[g] > 0]
        if len(used) < 2 or any(n - self.group_count[g] < 2 for g in used):
            return None
        sum_d = self._total_d()
        theta = np.array([self._combined(sum_d - self.group_sum_d[g], self.sum_q - float(self.group_q[g]),
                                         n - int(self.group_count[g]))[1] for g in used])
        k = len(used)
        se = math.sqrt((k - 1) / k * float(np.sum((theta - theta.mean()) ** 2)))
        estimate = self._combined(sum_d, self.sum_q, n)[1]
        half = _T975[k - 1] * se
        return estimate - half, estimate + half
