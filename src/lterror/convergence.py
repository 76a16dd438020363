"""The convergence rate of an algorithm's error, per frequency band, from a budget ladder.

A ladder (``budgets = [1, 2, 4, 8]`` in a study) renders N independent runs at each of several
budgets; each rung is its own descriptor (:attr:`lterror.Descriptor.rung`). Here the error power
of one run *in image units* (not per second),

    P(f, T) = mean_n a_n(f) / (tau spp_n),

with ``a_n`` the run's time-normalised radial power spectrum (METHOD.md 3.9-3.10, the
descriptor's ``ese_runs``), is fitted as ``P = C T^-alpha`` by least squares on
``log P`` against ``log T`` over the rungs, per band: the low, mid and high thirds of the bins
above DC, every bin (for the figure), and the total MSE (``mse_per_run / (tau spp_n)``). T is the
rung's *measured* mean seconds per run (a per-run overhead such as a renderer's start-up, a
burn-in or a cooldown check is part of it, and bends a fit made on nominal budgets), or with
``time="spp"`` its mean budget.

``alpha`` is an effective exponent over the ladder's range: 1 for unbiased Monte Carlo, below 1
slower (bias, the start-up of Markov chains, a photon radius shrinking), above 1 QMC-like. Its
95 % interval comes from a bootstrap: the runs are resampled within each rung (T with them) and
the fit repeated; the interval is ``alpha +- t se``, ``se`` the replicates' standard deviation
times ``sqrt(N / (N - 1))`` (a bootstrap's spread of a mean is low by that factor) and ``t``
Student's 97.5 % quantile with ``N - 1`` degrees of freedom (N of the smallest rung). Its coverage
is measured in ``benchmarks/convergence.py`` (docs/convergence.md).

With a reference the power is the variance plus the squared bias, split with the spectrum of
the mean error ``M`` (the descriptor's ``ese_of_mean``, ``E[M] = B + V / N``):

    variance part V = N / (N - 1) (P - M),   squared-bias part B = (N M - P) / (N - 1),

each fitted on its own. Their intervals are a delete-a-group jackknife (the runs in ten groups by
index, as bias2's interval; the same group left out of every rung; Student t), since ``M`` moves
with the runs left out and a bootstrap from the descriptor alone cannot resample it. Without a
reference the power is about the mean of the runs, low by ``refless_factor`` (``(N - 1) / N``),
which is divided out; a bias is then invisible, and for an algorithm whose backend declares it biased but consistent
the result says so (:attr:`LadderFit.notes`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from lterror.errors import InputError

__all__ = ["BandFit", "LadderFit", "ConvergenceResult", "convergence", "band_slices", "fit_rate", "t975", "BANDS"]

#: the bands of the fit, in order
BANDS = ("low", "mid", "high")
TIMES = ("seconds", "spp")


@dataclass(frozen=True)
class BandFit:
    """``P = C T^-alpha`` over a ladder's rungs for one band (or the total MSE).

    Attributes
    ----------
    alpha : float
        The fitted exponent (NaN where a rung's power is not positive).
    alpha_ci95 : tuple of float or None
        Its 95 % interval (module docstring; None where more than 2.5 % of the resamples have a
        power that is not positive: the interval is unbounded).
    log_c : float
        ``log C`` of the fit (natural log, T in the unit of ``time``).
    power : tuple of float
        The power at each rung (image units), in the order of ``LadderFit.times``.
    replicates : numpy.ndarray or None
        ``resamples x 2``: the bootstrap's ``(log C, alpha)`` (what time-to-target resamples).
    """

    alpha: float
    alpha_ci95: tuple[float, float] | None
    log_c: float
    power: tuple[float, ...]
    replicates: np.ndarray | None = field(default=None, repr=False, compare=False)

    def verdict(self, what: str, *, verb: str = "converge") -> str:
        """``"<what> converge at 1/T (alpha = 0.98 [0.91, 1.05])"``, ``"... slower than 1/T ..."``
        or ``"... faster than 1/T ..."``: slower/faster only where the interval excludes 1."""
        if not math.isfinite(self.alpha):
            return f"{what}: no rate (a rung's power is not positive)"
        if self.alpha_ci95 is None:
            return f"{what}: alpha = {self.alpha:.2f}, interval unbounded (some resamples' power is not positive)"
        lo, hi = self.alpha_ci95
        span = f"(alpha = {self.alpha:.2f} [{lo:.2f}, {hi:.2f}])"
        if hi < 1.0:
            return f"{what} {verb} slower than 1/T {span}"
        if lo > 1.0:
            return f"{what} {verb} faster than 1/T {span}"
        return f"{what} {verb} at 1/T {span}"

    def as_dict(self) -> dict:
        return {"alpha": _finite(self.alpha), "alpha_ci95": None if self.alpha_ci95 is None else list(self.alpha_ci95),
                "log_c": _finite(self.log_c), "power": [_finite(p) for p in self.power]}


@dataclass(frozen=True)
class LadderFit:
    """The convergence of one algorithm's ladder on one scene.

    ``rungs`` lists per rung its ``name``, ``multiple``, ``n``, ``spp``, ``seconds`` (measured
    mean per run); ``times`` the T of the fit per rung; ``bands`` the low/mid/high fits with
    ``band_bins`` their bin ranges ``[start, stop)``; ``mse`` the total MSE's; ``per_bin``
    ``(alpha, low, high)`` arrays over ``frequency`` (bin 0, DC, is NaN); ``parts`` with a
    reference ``{"variance": {...}, "bias2": {...}}`` of the same shape as ``bands`` plus ``mse``;
    ``notes`` what the fit cannot see.
    """

    scene: str | None
    algorithm: str
    time: str
    rungs: list[dict]
    times: tuple[float, ...]
    frequency: np.ndarray
    bands: dict[str, BandFit]
    band_bins: dict[str, tuple[int, int]]
    mse: BandFit
    per_bin: tuple[np.ndarray, np.ndarray, np.ndarray]
    parts: dict[str, dict[str, BandFit]] | None
    with_reference: bool
    notes: list[str]
    ese_means: list[np.ndarray] = field(default_factory=list, repr=False)

    def verdicts(self) -> list[str]:
        """One sentence per band and for the total, e.g. ``"low frequencies converge at 1/T (alpha =
        0.98 [0.91, 1.05])"``."""
        out = [self.bands[b].verdict(f"{b} frequencies") for b in BANDS] + [self.mse.verdict("the total MSE", verb="converges")]
        if self.parts:
            for part, fits in self.parts.items():
                what = "variance" if part == "variance" else "squared bias"
                out += [fits[b].verdict(f"the {what} of {b} frequencies", verb="converges") for b in BANDS
                        if math.isfinite(fits[b].alpha)]
        return out

    def as_dict(self) -> dict:
        d = {"scene": self.scene, "algorithm": self.algorithm, "time": self.time, "rungs": self.rungs,
             "times": list(self.times), "with_reference": self.with_reference, "notes": self.notes,
             "bands": {b: {**self.bands[b].as_dict(), "bins": list(self.band_bins[b])} for b in BANDS},
             "mse": self.mse.as_dict(),
             "per_bin": {"frequency": [float(f) for f in self.frequency],
                         "alpha": [_finite(x) for x in self.per_bin[0]],
                         "alpha_ci95": [[_finite(lo), _finite(hi)] for lo, hi in zip(self.per_bin[1], self.per_bin[2])]},
             "verdicts": self.verdicts()}
        if self.parts:
            d["parts"] = {part: {k: f.as_dict() for k, f in fits.items()} for part, fits in self.parts.items()}
        return d


@dataclass(frozen=True)
class ConvergenceResult:
    """Every ladder's fit; :meth:`save` writes ``RATES.json``."""

    fits: list[LadderFit]
    resamples: int
    seed: int

    def fit(self, algorithm: str, scene: str | None = None) -> LadderFit:
        for f in self.fits:
            if f.algorithm == algorithm and (scene is None or f.scene == scene):
                return f
        raise KeyError(algorithm)

    def as_dict(self) -> dict:
        return {"format": "lterror-rates", "format_version": 1, "resamples": self.resamples, "seed": self.seed,
                "confidence": 0.95, "fits": [f.as_dict() for f in self.fits]}

    def save(self, path: str | os.PathLike) -> str:
        """Write the rates as JSON (atomically): per algorithm and band ``alpha`` and ``alpha_ci95``."""
        import json

        from lterror.io.atomic import atomic_write_text, refuse_foreign_file

        target = Path(path)
        try:
            ours = json.loads(target.read_text(encoding="utf-8")).get("format") == "lterror-rates"
        except (OSError, ValueError, AttributeError):
            ours = False
        refuse_foreign_file(target, ours=ours, what="a rates file")
        try:
            atomic_write_text(target, json.dumps(self.as_dict(), indent=1, allow_nan=False) + "\n")
        except OSError as exc:
            raise InputError(f"{path}: cannot write the rates ({exc.strerror or exc}); choose a writable path") from None
        return str(path)


def _finite(x):
    x = float(x)
    return x if math.isfinite(x) else None


def band_slices(bins: int) -> dict[str, tuple[int, int]]:
    """The low, mid and high thirds of the bins above DC (bin 0), as ``[start, stop)``; sizes
    differ by at most one, the higher bands taking the extra bins."""
    edges = np.linspace(1, bins, 4)
    cut = [1, int(math.floor(edges[1])), int(math.floor(edges[2])), bins]
    if bins < 4:
        raise InputError(f"a convergence fit needs at least 4 frequency bins (got {bins}): analyse an 8 x 8 region or larger")
    return {b: (cut[i], cut[i + 1]) for i, b in enumerate(BANDS)}


def fit_rate(times: np.ndarray, power: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares ``log P = log C - alpha log T`` for the columns of ``power``.

    Parameters
    ----------
    times : array_like
        ``(..., R)`` T per rung.
    power : array_like
        ``(..., R, K)``: K series over the R rungs; a non-positive power gives NaN.

    Returns
    -------
    (log_c, alpha) : arrays of shape ``(..., K)``
    """
    x = np.log(np.asarray(times, dtype=np.float64))[..., :, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        y = np.log(np.where(power > 0, power, np.nan))
    xc = x - x.mean(axis=-2, keepdims=True)
    ym = y.mean(axis=-2, keepdims=True)
    slope = (xc * (y - ym)).sum(axis=-2) / (xc * xc).sum(axis=-2)
    log_c = ym[..., 0, :] - slope * x.mean(axis=-2)
    return log_c, -slope


def _rung_series(d, bands: dict[str, tuple[int, int]], bins: int) -> dict:
    """Per run of one rung: its power per bin, per band and its MSE, in image units; and the
    rung's mean-error spectrum, seconds and budgets."""
    if d.ese_runs is None:
        raise InputError(f"{d.name!r}: the descriptor has no per-run spectra (ese_runs); analyse its runs "
                         "again with this lterror (`lterror analyze`)")
    spp = np.array([float(r["spp"]) for r in d.runs]) if len(d.runs) == d.n else np.full(d.n, float(d.mean_spp))
    seconds = (np.array([float(r["seconds"]) for r in d.runs]) if len(d.runs) == d.n
               else np.full(d.n, float(d.time_per_sample) * float(d.mean_spp)))
    unit = float(d.time_per_sample) * spp  # a_n = |FFT(e_n)|^2 * tau spp_n: divide to get image units
    a = np.asarray(d.ese_runs, dtype=np.float64) / unit[:, None]
    # reference-less: the errors are about the mean of the runs, low by the refless factor
    factor = 1.0 if str(d.reference) != "mean" else float(d.refless_factor or 1.0)
    a = a / factor
    m = np.asarray(d.mse_per_run, dtype=np.float64) / unit / factor
    cols = [a[:, :bins]] + [a[:, lo:hi].mean(axis=1, keepdims=True) for lo, hi in bands.values()] + [m[:, None]]
    jack = None
    if str(d.reference) != "mean" and d.ese_of_mean_jackknife is not None and d.run_group is not None:
        mu = np.asarray(d.ese_of_mean_jackknife, dtype=np.float64) / (float(d.time_per_sample) * float(d.mean_spp))
        jack = {"groups": np.asarray(d.run_group, dtype=np.int64),
                "mean_error": np.concatenate([mu[:, :bins]] + [mu[:, lo:hi].mean(axis=1, keepdims=True)
                                                               for lo, hi in bands.values()]
                                             + [np.asarray(d.mse_of_mean_jackknife, dtype=np.float64)[:, None]], axis=1)}
    mean_err = None
    if str(d.reference) != "mean" and d.ese_of_mean is not None and d.bias2 is not None:
        mu = np.asarray(d.ese_of_mean, dtype=np.float64) / (float(d.time_per_sample) * float(d.mean_spp))
        mean_err = np.concatenate([mu[:bins]] + [[mu[lo:hi].mean()] for lo, hi in bands.values()]
                                  + [[float(d.bias2) + float(d.variance_combined or 0.0)]])
    return {"x": np.concatenate(cols, axis=1), "seconds": seconds, "spp": spp, "mean_error": mean_err, "jack": jack}


#: two-sided 95 % Student t quantiles for 1..9 degrees of freedom (the jackknife's groups - 1)
_T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}


def t975(df: int) -> float:
    """The two-sided 95 % quantile of Student's t with ``df`` degrees of freedom."""
    if df in _T975:
        return _T975[df]
    from scipy.stats import t as student_t

    return float(student_t.ppf(0.975, max(df, 1)))


def _split(series: list[dict], times: np.ndarray, t_of, labels: list[str]) -> dict[str, dict[str, BandFit]] | None:
    """With a reference: the variance and squared-bias parts' fits, ``V = N / (N - 1) (P - M)`` and
    ``B = (N M - P) / (N - 1)`` per rung, and their intervals from the delete-a-group jackknife
    (the same group g left out of every rung; Student t with groups - 1 degrees of freedom): the
    spectrum of the mean M moves with the runs left out, which a bootstrap from the descriptor
    cannot resample."""
    def parts(x, m, t):
        n = x.shape[0]
        p = x.mean(axis=0)
        return n / (n - 1) * (p - m), (n * m - p) / (n - 1)

    full = [parts(s["x"], s["mean_error"], None) for s in series]
    var = np.stack([f[0] for f in full])
    bias = np.stack([f[1] for f in full])
    groups = None
    if all(s["jack"] is not None for s in series):
        groups = sorted(set.intersection(*(set(np.unique(s["jack"]["groups"]).tolist()) for s in series)))
        groups = [g for g in groups if all(np.sum(s["jack"]["groups"] != g) >= 2 for s in series)]
    jack = []
    for g in groups or []:
        keep = [s["jack"]["groups"] != g for s in series]
        pv = [parts(s["x"][k], s["jack"]["mean_error"][g], None) for s, k in zip(series, keep)]
        tg = np.array([t_of(s)[k].mean() for s, k in zip(series, keep)])
        jack.append((tg, np.stack([p[0] for p in pv]), np.stack([p[1] for p in pv])))
    out = {}
    for name, power, idx in (("variance", var, 1), ("bias2", bias, 2)):
        log_c, alpha = fit_rate(times, power)
        k = len(jack)
        if k >= 2:
            reps = np.stack([fit_rate(j[0], j[idx])[1] for j in jack])
            with np.errstate(invalid="ignore"):
                se = np.sqrt((k - 1) / k * np.sum((reps - reps.mean(axis=0)) ** 2, axis=0))
            half = t975(k - 1) * se
        else:
            half = np.full(alpha.shape, np.nan)
        fits = {}
        for c, label in enumerate(labels):
            if label == "bin":
                continue
            ok = np.isfinite(alpha[c]) and np.isfinite(half[c])
            fits[label] = BandFit(alpha=float(alpha[c]), log_c=float(log_c[c]),
                                  alpha_ci95=(float(alpha[c] - half[c]), float(alpha[c] + half[c])) if ok else None,
                                  power=tuple(float(x) for x in power[:, c]))
        out[name] = fits
    return out


def _biased_without_reference(d) -> bool:
    facts = (d.study_facts or {}).get("facts") or []
    return str(d.reference) == "mean" and any(f.get("consistent_biased") for f in facts)


def convergence(descriptors: Sequence, *, time: str = "seconds", resamples: int = 2000,
                seed: int = 0) -> ConvergenceResult:
    """Fit the convergence rate of every ladder among ``descriptors``, per frequency band.

    Parameters
    ----------
    descriptors : sequence of Descriptor or path-like
        The rungs of one or more ladders (descriptors with ``rung``, as ``lterror analyze`` writes
        them for a study with ``budgets``); a ladder needs at least two rungs. Others are ignored.
    time : {"seconds", "spp"}, keyword-only
        T of the fit: the rung's measured mean seconds per run (default), or its mean budget.
    resamples, seed : int, keyword-only
        Bootstrap resamples (runs within each rung) and the seed, so that a result is reproducible.

    Returns
    -------
    ConvergenceResult
        One :class:`LadderFit` per (scene, algorithm) with a ladder, in the order first seen.

    Raises
    ------
    InputError
        No ladder of two rungs or more, rungs that cannot be compared (error kind, reference mode,
        region), or a descriptor without per-run spectra.
    """
    from lterror.descriptor import Descriptor, check_comparable, load

    if time not in TIMES:
        raise InputError(f"time = {time!r} is not known; allowed values: {', '.join(TIMES)}")
    ds = [d if isinstance(d, Descriptor) else load(d) for d in descriptors]
    ladders: dict[tuple, list] = {}
    for d in ds:
        if d.rung is not None:
            ladders.setdefault((d.scene, d.rung["ladder"]), []).append(d)
    ladders = {k: v for k, v in ladders.items() if len({d.rung["multiple"] for d in v}) >= 2}
    if not ladders:
        names = ", ".join(repr(d.name) for d in ds[:5])
        raise InputError(f"no budget ladder among the descriptors ({names}): give the descriptors of at least two "
                         "rungs of one algorithm (a study's [[algorithm]] with budgets = [1, 2, 4, 8], then "
                         "`lterror generate` and `lterror analyze`)")
    rng = np.random.default_rng(seed)
    fits = []
    for (scene, algorithm), rungs in ladders.items():
        check_comparable(rungs)
        rungs = sorted(rungs, key=lambda d: d.rung["multiple"])
        fits.append(_fit_ladder(scene, algorithm, rungs, time, resamples, rng))
    return ConvergenceResult(fits=fits, resamples=resamples, seed=seed)


def _fit_ladder(scene, algorithm, rungs, time, resamples, rng) -> LadderFit:
    bins = min(len(d.frequency) for d in rungs)
    bands = band_slices(bins)
    series = [_rung_series(d, bands, bins) for d in rungs]
    t_of = (lambda s: s["seconds"]) if time == "seconds" else (lambda s: s["spp"])
    times = np.array([t_of(s).mean() for s in series])
    if np.any(times <= 0) or len(set(np.round(np.log(times), 12))) < 2:
        raise InputError(f"{algorithm!r}: the rungs' {time} ({', '.join(f'{t:g}' for t in times)}) do not span a "
                         "range; a ladder needs rungs of different budgets")
    power = np.stack([s["x"].mean(axis=0) for s in series])  # R x K
    # bootstrap: runs (and their T) resampled within each rung; B x R x K
    boot_p = np.empty((resamples, len(series), power.shape[1]))
    boot_t = np.empty((resamples, len(series)))
    for r, s in enumerate(series):
        n = s["x"].shape[0]
        w = rng.multinomial(n, np.full(n, 1.0 / n), size=resamples) / n
        boot_p[:, r] = w @ s["x"]
        boot_t[:, r] = w @ t_of(s)
    with_reference = all(s["mean_error"] is not None for s in series)
    labels = ["bin"] * bins + list(BANDS) + ["mse"]

    n_min = min(s["x"].shape[0] for s in series)
    q = t975(n_min - 1)

    def fit_all(p, bp):
        log_c, alpha = fit_rate(times, p)
        blog_c, balpha = fit_rate(boot_t, bp)
        bad = ~np.isfinite(balpha)
        # the bootstrap's spread of alpha, unbiased for the runs' (N - 1) / N, times Student's t
        # with N - 1 degrees of freedom: the percentile interval covered 0.88 at N = 8 and 16
        with np.errstate(invalid="ignore"):
            se = np.nanstd(np.where(bad, np.nan, balpha), axis=0, ddof=1) * math.sqrt(n_min / (n_min - 1))
        unbounded = (bad.mean(axis=0) > 0.025) | ~np.isfinite(se) | ~np.isfinite(alpha)
        lo, hi = np.where(unbounded, np.nan, alpha - q * se), np.where(unbounded, np.nan, alpha + q * se)
        out = {}
        for k, label in enumerate(labels):
            if label == "bin":
                continue
            ci = None if unbounded[k] or not np.isfinite(lo[k]) else (float(lo[k]), float(hi[k]))
            out[label] = BandFit(alpha=float(alpha[k]), alpha_ci95=ci, log_c=float(log_c[k]),
                                 power=tuple(float(x) for x in p[:, k]),
                                 replicates=np.stack([blog_c[:, k], balpha[:, k]], axis=1))
        alpha_bin = alpha[:bins].copy()
        alpha_bin[0] = np.nan
        lo_b, hi_b = lo[:bins].copy(), hi[:bins].copy()
        lo_b[0] = hi_b[0] = np.nan
        return out, (alpha_bin, lo_b, hi_b)

    total, per_bin = fit_all(power, boot_p)
    parts = _split(series, times, t_of, labels) if with_reference else None
    notes = []
    if any(_biased_without_reference(d) for d in rungs):
        notes.append(f"{algorithm} is declared biased but consistent by its renderer, and these descriptors have no "
                     "reference: its bias is invisible here (the error is measured about the mean of its own runs), "
                     "so the rates are of its variance only; analyse the rungs with a reference to see the bias's rate")
    if time == "seconds":
        notes.append("T is the measured mean seconds per run: a per-run overhead (start-up, a burn-in, a cooldown "
                     "check) is part of it and makes alpha differ from the rate per sample (time='spp')")
    return LadderFit(scene=scene, algorithm=algorithm, time=time,
                     rungs=[{"name": d.name, "multiple": int(d.rung["multiple"]), "n": int(d.n),
                             "spp": float(s["spp"].mean()), "seconds": float(s["seconds"].mean())}
                            for d, s in zip(rungs, series)],
                     times=tuple(float(t) for t in times), frequency=np.asarray(rungs[0].frequency[:bins]),
                     bands={b: total[b] for b in BANDS}, band_bins=bands, mse=total["mse"], per_bin=per_bin,
                     parts=parts, with_reference=with_reference, notes=notes,
                     ese_means=[np.asarray(d.ese_mean[:bins]) for d in rungs])
