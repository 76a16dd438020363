"""The paper's findings as checks: each a plain function of descriptors (or curves) returning
:class:`Finding` rows, so that a check can be fed synthetic descriptors that pass and that fail.

A finding states what was *measured*, its *interval* (95 % unless the threshold says otherwise),
the *threshold* it is held to and the *verdict*: ``pass`` or ``fail`` for a checked finding,
``measured`` for a reported row (a number the paper shows, with no threshold), ``not checked``
where a precondition failed (the reason in ``note``: e.g. two algorithms whose mean images
disagree, whose "variance" is not comparable error). Thresholds come from measurements made when
the reproduction was specified (issue 19) and from this project's benchmarks where named.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Mapping, Sequence

import numpy as np

from lterror.reproduce.measures import (Measured, band_power, low_high_ratio, ratio_of_measures,
                                        tail_over_mean)

PASS, FAIL, MEASURED, NOT_CHECKED = "pass", "fail", "measured", "not checked"

#: PT's low/high ratio must lie in this range (measured 1.02 on ajar, 0.83 on caustic at 128², N = 40)
FLAT_RANGE = (0.7, 1.3)
#: PSSMLT's low/high ratio over PT's (measured 2.4 on caustic, 2.2 on ajar)
MLT_LOW_FREQUENCY_GAIN = 1.5
#: the large-step ordering is checked with intervals only from this N on (at N = 19 the order holds
#: 9 times in 10: benchmarks/metropolis_rates.py)
ORDER_MIN_RUNS = 50
#: the proxy of the test integrand within this factor of sigma^2/N (the test suite's band)
INTEGRAND_FACTOR = 1.6
#: confidence of each interval of the smaller-N check (four checks: at most 2 % nominal in all)
STABLE_CONFIDENCE = 0.995


@dataclass(frozen=True)
class Finding:
    """One row of the reproduction's table (and of ``findings.json``)."""

    experiment: str
    finding: str
    measured: float | None
    interval: tuple[float, float] | None
    threshold: str
    verdict: str
    note: str = ""

    def as_json(self) -> dict:
        d = asdict(self)
        d["measured"] = _finite(self.measured)
        d["interval"] = None if self.interval is None else [_finite(x) for x in self.interval]
        return d


def _finite(x):
    return None if x is None or not math.isfinite(float(x)) else float(x)


def _row(experiment: str, finding: str, m: Measured | None, threshold: str, ok: bool | None, note: str = "") -> Finding:
    verdict = MEASURED if ok is None else (PASS if ok else FAIL)
    return Finding(experiment, finding, None if m is None else m.value, None if m is None else m.interval,
                   threshold, verdict, note)


def not_checked(experiment: str, finding: str, threshold: str, why: str) -> Finding:
    """A finding whose precondition failed: neither passed nor failed."""
    return Finding(experiment, finding, None, None, threshold, NOT_CHECKED, why)


def means_agree(experiment: str, scene: str, a, b, *, disagreement_is_finding: bool = False) -> Finding:
    """The two algorithms' mean images agree within their noise (the precondition of comparing
    their error): the share of region pixels whose means differ significantly
    (:func:`lterror.report.compare.mean_disagreement`, per pixel p < 0.05) is at most
    :data:`~lterror.report.compare.DISAGREEMENT_SHARE`, and the image means differ by at most
    :data:`~lterror.report.compare.IMAGE_MEAN_Z` standard errors
    (:func:`~lterror.report.compare.image_mean_z`: the per-pixel share has little power against a
    small bias spread over the whole image). With ``disagreement_is_finding`` (an algorithm that
    may be biased at short budgets, such as PSSMLT's start-up), a disagreement is a reported row,
    not a failure: the finding is then the disagreement, and its error is not compared."""
    from lterror.report.compare import DISAGREEMENT_SHARE, IMAGE_MEAN_Z, image_mean_z, mean_disagreement

    share = mean_disagreement(a, b)
    what = f"{scene}: the mean images of {a.name} and {b.name} agree"
    threshold = f"share of differing pixels <= {DISAGREEMENT_SHARE:g}, image means within {IMAGE_MEAN_Z:g} s.e."
    if share is None:
        return not_checked(experiment, what, threshold, "not comparable (relative error or different regions)")
    z = image_mean_z(a, b)
    ok = share <= DISAGREEMENT_SHARE and (z is None or abs(z) <= IMAGE_MEAN_Z)
    note = "" if z is None else f"image means differ by {z:+.2f} s.e."
    if not ok:
        note += ("; " if note else "") + ("the means differ: one is biased at this budget (e.g. a Markov chain's "
                                          "start-up), so its error is not compared")
    verdict = PASS if ok else (MEASURED if disagreement_is_finding else FAIL)
    return Finding(experiment, what, share, None, threshold, verdict, note)


def is_flat(experiment: str, scene: str, desc, *, limits: tuple[float, float] = FLAT_RANGE) -> Finding:
    """White error: the ESE mean's low/high ratio (:func:`low_high_ratio`) within ``limits``."""
    m = low_high_ratio(desc)
    return _row(experiment, f"{scene}: {desc.name}'s ensemble mean is flat (low/high ratio)", m,
                f"in [{limits[0]:g}, {limits[1]:g}]", limits[0] <= m.value <= limits[1])


def more_low_frequency(experiment: str, scene: str, mlt, pt, *, factor: float = MLT_LOW_FREQUENCY_GAIN) -> Finding:
    """Correlated error: ``mlt``'s low/high ratio at least ``factor`` times ``pt``'s."""
    m = ratio_of_measures(mlt, pt, "low_high")
    return _row(experiment, f"{scene}: {mlt.name}'s low/high ratio over {pt.name}'s", m, f">= {factor:g}",
                m.value >= factor)


def wider_tail(experiment: str, scene: str, mlt, pt) -> Finding:
    """Outlier runs: ``mlt``'s 90-100 % band over its mean (:func:`tail_over_mean`) above ``pt``'s."""
    m = ratio_of_measures(mlt, pt, "tail")
    a, b = tail_over_mean(mlt), tail_over_mean(pt)
    return _row(experiment, f"{scene}: {mlt.name}'s 90-100 % band over its mean, over {pt.name}'s", m, "> 1",
                m.value > 1.0, f"{mlt.name} {a.value:.3g}, {pt.name} {b.value:.3g}")


def large_steps_ordered(experiment: str, by_rate: Mapping[float, object], *,
                        min_runs: int = ORDER_MIN_RUNS) -> list[Finding]:
    """Fewer large mutations, more low-frequency error: for each neighbouring pair of rates the
    lower rate's low/high ratio over the higher one's, with its interval above 1 (checked from
    ``min_runs`` runs on; below, only the lowest rate against the highest, on its value)."""
    rates = sorted(by_rate, reverse=True)
    n = min(int(by_rate[r].n) for r in rates)
    out = []
    for hi_rate, lo_rate in zip(rates, rates[1:]):
        m = ratio_of_measures(by_rate[lo_rate], by_rate[hi_rate], "low_high")
        what = f"low/high ratio at large-step rate {lo_rate:g} over rate {hi_rate:g}"
        if n >= min_runs:
            out.append(_row(experiment, what, m, "interval above 1", m.interval is not None and m.interval[0] > 1))
        else:
            out.append(_row(experiment, what, m, f"checked from N = {min_runs}", None,
                            f"N = {n}: the order of neighbouring rates is not established at this N"))
    if n < min_runs and len(rates) >= 2:
        m = ratio_of_measures(by_rate[rates[-1]], by_rate[rates[0]], "low_high")
        out.append(_row(experiment, f"low/high ratio at large-step rate {rates[-1]:g} over rate {rates[0]:g}", m,
                        "> 1", m.value > 1.0))
    return out


def stable_at_small_n(experiment: str, small, full) -> list[Finding]:
    """The N = all value of the MSE and of the ESE mean in each band inside the smaller ensemble's
    :data:`STABLE_CONFIDENCE` interval, all per sample (divided by each ensemble's tau: per second,
    a subset rendered while the machine was busier would differ by its timing alone). ``small``'s
    runs are the first of ``full``'s, as in the paper's "smaller N of short renderings"; with four
    checks at 99.5 % the nominal chance of a false failure is at most 2 % (measured:
    docs/reproduce.md)."""
    from lterror.stats import mean_interval

    out = []
    lo, hi = mean_interval(np.asarray(small.mse_per_run) / float(small.time_per_sample), confidence=STABLE_CONFIDENCE)
    value = float(full.mse) / float(full.time_per_sample)
    out.append(Finding(experiment, f"MSE per sample of all {full.n} runs inside the interval of the first {small.n}",
                       value, (lo, hi), f"inside the {STABLE_CONFIDENCE:.1%} interval", PASS if lo <= value <= hi else FAIL))
    for band in ("low", "mid", "high"):
        s = band_power(small, band, confidence=STABLE_CONFIDENCE, per_sample=True)
        f = band_power(full, band, per_sample=True)
        ok = s.interval is not None and s.interval[0] <= f.value <= s.interval[1]
        out.append(Finding(experiment, f"ESE mean per sample ({band} band) of all {full.n} runs inside that of the "
                           f"first {small.n}", f.value, s.interval, f"inside the {STABLE_CONFIDENCE:.1%} interval",
                           PASS if ok else FAIL))
    return out


def tail_spread(desc) -> float:
    """How uncertain the 90-100 % band is: the width on the log scale, log(high / low), of the
    bootstrap interval of :func:`tail_over_mean` (NaN without an interval)."""
    m = tail_over_mean(desc)
    return float(np.log(m.high / m.low)) if m.interval is not None and m.low > 0 else float("nan")


def tails_settle(experiment: str, by_n: Sequence) -> list[Finding]:
    """How the tails settle as N grows: the spread of the 90-100 % band (:func:`tail_spread`) at
    each N, reported rows. Not held to a threshold: at N = 10 the band is one run, and a bootstrap
    of one run's band is degenerate (at the default size the spread was 0.10 at N = 10, 0.15 at
    40, 0.13 at 80), so the paper's "tails become noisy first" is shown by the figures."""
    ds = sorted(by_n, key=lambda d: int(d.n))
    return [Finding(experiment, f"spread of the 90-100 % band at N = {d.n} (log of its interval's high/low)",
                    tail_spread(d), None, "reported", MEASURED) for d in ds]


def integrand_proxy(experiment: str, curves, ns: Sequence[int], *, factor: float = INTEGRAND_FACTOR) -> list[Finding]:
    """The proxy estimate of the test integrand's MSE at each N in ``ns`` within ``factor`` of
    sigma^2/N (METHOD.md section 5)."""
    out = []
    for n in ns:
        i = int(np.searchsorted(curves.k, n))
        if i >= len(curves.k) or curves.k[i] != n:
            raise ValueError(f"integrand_proxy: the curves have no point at N = {n}")
        ratio = float(curves.proxy[i] / curves.closed_form[i])
        out.append(Finding(experiment, f"integrand: proxy over sigma^2/N at N = {n}", ratio, None,
                           f"in [1/{factor:g}, {factor:g}]", PASS if 1 / factor <= ratio <= factor else FAIL))
    return out


def lower_total_error(experiment: str, scene: str, better, worse) -> Finding:
    """``better``'s error at equal spp below ``worse``'s: the image MSE times the run's spp,
    ``m_n / tau`` (constant over spp for independent samples, and fair where a sampler rounds its
    budget up), compared by the ratio's 95 % interval (bootstrap-t,
    :func:`lterror.report.compare.ratio_interval`) below 1."""
    from lterror.report.compare import ratio_interval

    def per_sample(d):
        return np.asarray(d.mse_per_run, dtype=np.float64) / float(d.time_per_sample)

    ratio, lo, hi = ratio_interval(per_sample(better), per_sample(worse))
    return Finding(experiment, f"{scene}: {better.name}'s MSE at equal spp over {worse.name}'s", ratio, (lo, hi),
                   "interval below 1", PASS if hi < 1.0 else FAIL,
                   f"{better.mean_spp:.3g} and {worse.mean_spp:.3g} spp; compared per sample (MSE x spp)")


def convergence_ratio(experiment: str, scene: str, short, long, *, factor: float) -> list[Finding]:
    """Per band, the time-normalised ESE mean of the ``long`` runs (``factor`` times the budget)
    over the ``short`` ones' (METHOD.md section 4: 1 where the error falls as 1/T, above 1 where it
    falls slower), with the effective rate alpha = 1 - log(ratio) / log(factor) (P ~ T^-alpha)."""
    out = []
    for band in ("low", "mid", "high"):
        m = ratio_of_measures(long, short, band)
        alpha = 1.0 - math.log(m.value) / math.log(factor)
        note = f"alpha = {alpha:.3g}"
        if m.interval is not None:
            note += f" [{1 - math.log(m.interval[1]) / math.log(factor):.3g}, " \
                    f"{1 - math.log(m.interval[0]) / math.log(factor):.3g}]"
        out.append(_row(experiment, f"{scene}: {long.name} over {short.name}, {band} band (time normalised)", m,
                        "reported (1: converges as 1/T)", None, note))
    return out


def wins_somewhere(experiment: str, scene: str, mlt, pt) -> Finding:
    """The paper's point that MLT can lose on MSE while winning on some lighting effects: the
    share of the image where ``mlt``'s per-pixel error variance is lower than ``pt``'s at equal
    time, by the winner map (:func:`lterror.maps.winner_map`: Welch tests, false discovery rate 5 %
    over the pixels), zero included. A reported row."""
    from lterror.maps import winner_map

    w = winner_map(mlt, pt, fdr=0.05)
    return Finding(experiment, f"{scene}: share of the image where {mlt.name} wins at equal time (winner map)",
                   float(w.share_a), None, "reported (FDR 5 %)", MEASURED,
                   f"{pt.name} wins {w.share_b:.1%}")


def blotchiest_tile(experiment: str, scene: str, mlt, pt) -> Finding:
    """Where the chains break up: the largest low/high ratio of a tile's ensemble mean (local ESE,
    :func:`lterror.maps.local_ese`) of ``mlt`` over ``pt``'s largest. A reported row."""
    from lterror.maps import local_ese

    a, b = local_ese(mlt), local_ese(pt)
    ra, rb = float(np.nanmax(a.ratio)), float(np.nanmax(b.ratio))
    tile = np.unravel_index(int(np.nanargmax(a.ratio)), a.ratio.shape)
    return Finding(experiment, f"{scene}: the blotchiest tile's low/high ratio, {mlt.name} over {pt.name} (local ESE)",
                   ra / rb, None, "reported", MEASURED,
                   f"{mlt.name} {ra:.3g} in tile (row {tile[0]}, column {tile[1]}) of {a.tiles}x{a.tiles}; "
                   f"{pt.name} {rb:.3g}")


def ladder_rates(experiment: str, scene: str, rungs: Sequence, *, time: str = "seconds") -> list[Finding]:
    """Per band, the effective rate alpha of P ~ T^-alpha over a budget ladder's rungs
    (:func:`lterror.convergence`, bootstrap over runs within each rung), and with a reference the
    squared-bias part's; reported rows (alpha = 1: converges as 1/T)."""
    from lterror.convergence import convergence

    (fit,) = convergence(list(rungs), time=time).fits
    out = []
    for band, f in fit.bands.items():
        out.append(Finding(experiment, f"{scene}: {fit.algorithm}, {band} band: alpha (P ~ T^-alpha, T in {time})",
                           f.alpha, f.alpha_ci95, "reported (1: converges as 1/T)", MEASURED, f.verdict(band)))
    for band, f in ((fit.parts or {}).get("bias2") or {}).items():
        power = ", ".join(f"{p:.3g}" for p in f.power)
        out.append(Finding(experiment, f"{scene}: {fit.algorithm}, {band} band: alpha of the squared bias",
                           f.alpha, f.alpha_ci95, "reported", MEASURED,
                           f"its power per rung (image units, shortest first): {power}"))
    return out
