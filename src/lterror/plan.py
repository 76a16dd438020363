"""How many runs a study needs, from a pilot study's per-run MSEs.

Two questions, each answered by resampling the pilot's ``m_n`` (their heavy tails included, as
far as the pilot saw them):

- **interval width**: the N at which the 95 % interval of ``mse`` is expected to be ``width``
  wide relative to ``mse`` (``(high - low) / mse``). For each N tried, many ensembles of N values
  are drawn with replacement from the pilot, and the width of each one's Student t interval
  ``2 t_{0.975, N-1} s / (sqrt(N) mean)`` averaged; N is the smallest whose average width is at
  most ``width`` (doubling, then bisection, with the same random numbers for every N). The
  descriptor's own interval is the bootstrap-t (:func:`lterror.stats.mean_interval`), which for
  these sizes has about the t interval's width; ``tests/test_plan.py`` checks the prediction
  against the N whose bootstrap-t intervals have that width in simulation.
- **power**: the N per algorithm at which a ratio ``ratio`` between two algorithms' mse is found
  (the log-ratio interval at 95 % excludes 1) with probability 0.8 and 0.95: ensembles of N are
  drawn from the pilot and from the other pilot (or the same one) scaled so that the ratio of
  their means is ``ratio``, and the share of draws whose interval excludes 1 is the power.

A pilot with a heavy tail (tail index below 2, :func:`lterror.stats.tail_index`) may have an
infinite variance: then every N here is a lower bound, and the result says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from lterror.errors import InputError

__all__ = ["Plan", "plan", "runs_for_width", "runs_for_power", "MAX_PLANNED_RUNS"]

#: the largest N the search tries (the seed layout's runs per pair)
MAX_PLANNED_RUNS = 1 << 20


@dataclass(frozen=True)
class Plan:
    """What :func:`plan` found for one pilot descriptor.

    ``n_for_width`` the N for an mse interval of relative ``width`` (None beyond
    MAX_PLANNED_RUNS); ``n_for_power`` ``{power: N}`` to find ``ratio`` against ``against`` (the
    pilot itself, scaled, when None); ``width_now`` the pilot's own relative interval width.
    """

    name: str
    scene: str | None
    n_pilot: int
    cv: float
    width: float
    width_now: float
    n_for_width: int | None
    ratio: float
    against: str | None
    n_for_power: dict = field(default_factory=dict)
    notes: tuple[str, ...] = ()


def _pilot(d) -> np.ndarray:
    m = np.asarray(d.mse_per_run, dtype=np.float64) / float(d.refless_factor or 1.0)
    if m.size < 4:
        raise InputError(f"{d.name!r}: a pilot of {m.size} runs is too small to plan from; render at least 8")
    if not np.all(np.isfinite(m)) or m.mean() <= 0:
        raise InputError(f"{d.name!r}: the pilot's per-run mse are not positive finite numbers")
    return m


def _t975(n: np.ndarray) -> np.ndarray:
    from scipy.stats import t as student_t

    return student_t.ppf(0.975, np.maximum(np.asarray(n) - 1, 1))


def _smallest(ok, start: int) -> int | None:
    """The smallest N >= 2 with ``ok(N)``, assuming ok is monotone: doubling from ``start``, then
    bisection."""
    lo, hi = 1, max(2, int(start))
    while not ok(hi):
        lo, hi = hi, hi * 2
        if hi > MAX_PLANNED_RUNS:
            return None
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if ok(mid):
            hi = mid
        else:
            lo = mid
    return hi


def expected_width(pilot: np.ndarray, n: int, *, draws: int = 400, seed: int = 0) -> float:
    """The average relative width of the t interval of the mean of ``n`` values drawn with
    replacement from ``pilot`` (``draws`` ensembles)."""
    rng = np.random.default_rng(seed)
    widths = np.empty(draws)
    chunk = max(1, int(4_000_000 // max(n, 1)))
    for start in range(0, draws, chunk):
        k = min(chunk, draws - start)
        x = pilot[rng.integers(0, pilot.size, (k, n))]
        widths[start:start + k] = 2 * _t975(n) * x.std(axis=1, ddof=1) / math.sqrt(n) / x.mean(axis=1)
    return float(widths.mean())


def runs_for_width(pilot: np.ndarray, *, width: float = 0.10, draws: int = 400, seed: int = 0) -> int | None:
    """The N whose 95 % mse interval is expected to be ``width`` wide relative to mse (module
    docstring); None beyond :data:`MAX_PLANNED_RUNS`."""
    if not 0 < width < 10:
        raise InputError(f"--ci-width {width!r}: give the relative width as a fraction or percent, e.g. 10%")
    pilot = np.asarray(pilot, dtype=np.float64)
    cv = pilot.std(ddof=1) / pilot.mean()
    guess = max(2, int((2 * 1.96 * cv / width) ** 2 / 2))
    return _smallest(lambda n: expected_width(pilot, n, draws=draws, seed=seed) <= width, guess)


def power(a: np.ndarray, b: np.ndarray, ratio: float, n: int, *, draws: int = 1000, seed: int = 0) -> float:
    """The chance that ensembles of ``n`` runs drawn from ``a`` and from ``b`` scaled to
    ``ratio * mean(a)`` give a 95 % log-ratio interval (delta method, t quantile) that excludes 1."""
    rng = np.random.default_rng(seed)
    b = b * (ratio * a.mean() / b.mean())
    found = 0
    chunk = max(1, int(2_000_000 // max(n, 1)))
    q = float(_t975(n))
    for start in range(0, draws, chunk):
        k = min(chunk, draws - start)
        xa = a[rng.integers(0, a.size, (k, n))]
        xb = b[rng.integers(0, b.size, (k, n))]
        ma, mb = xa.mean(axis=1), xb.mean(axis=1)
        se = np.sqrt((xa.std(axis=1, ddof=1) / ma) ** 2 / n + (xb.std(axis=1, ddof=1) / mb) ** 2 / n)
        found += int(np.sum(np.abs(np.log(ma / mb)) > q * se))
    return found / draws


def runs_for_power(a: np.ndarray, b: np.ndarray | None = None, *, ratio: float = 0.8, power_wanted: float = 0.8,
                   draws: int = 1000, seed: int = 0) -> int | None:
    """The N per algorithm at which a ratio ``ratio`` of mse is found with ``power_wanted``."""
    if not (0 < ratio < 1 or ratio > 1):
        raise InputError(f"--ratio {ratio!r}: give the ratio of two algorithms' mse to detect, e.g. 0.8 (not 1)")
    a = np.asarray(a, dtype=np.float64)
    b = a if b is None else np.asarray(b, dtype=np.float64)
    cv2 = (a.std(ddof=1) / a.mean()) ** 2 + (b.std(ddof=1) / b.mean()) ** 2
    guess = max(2, int(cv2 * ((1.96 + 0.84) / math.log(ratio)) ** 2 / 2))
    return _smallest(lambda n: power(a, b, ratio, n, draws=draws, seed=seed) >= power_wanted, guess)


def plan(descriptors: Sequence, *, width: float = 0.10, ratio: float = 0.8, powers=(0.8, 0.95),
         draws: int = 1000, seed: int = 0) -> list[Plan]:
    """How many runs each pilot descriptor needs (module docstring).

    Parameters
    ----------
    descriptors : sequence of Descriptor or path-like
        Pilot descriptors. With two or more of one scene, the power is to tell each from the
        first of its scene (the first against the second); alone, against itself scaled by ``ratio``.
    width : float, keyword-only
        Wanted relative width of the 95 % mse interval (0.10: 10 %).
    ratio : float, keyword-only
        The ratio of two algorithms' mse to be found.
    powers : tuple of float, keyword-only
        The chances of finding it.
    draws, seed : int, keyword-only
        Simulated ensembles per N tried, and the seed.
    """
    from lterror.descriptor import Descriptor, load

    ds = [d if isinstance(d, Descriptor) else load(d) for d in descriptors]
    if not ds:
        raise InputError("no pilot descriptors given")
    out = []
    by_scene: dict = {}
    for d in ds:
        by_scene.setdefault(d.scene, []).append(d)
    for d in ds:
        a = _pilot(d)
        group = by_scene[d.scene]
        other = None if len(group) < 2 else (group[1] if d is group[0] else group[0])
        b = None if other is None else _pilot(other)
        notes = []
        if d.heavy_tail:
            notes.append(f"the pilot's tail index is {d.tail_index:.2g} (below 2): its variance may be infinite, so "
                         "these N are lower bounds")
        cv = float(a.std(ddof=1) / a.mean())
        lo, hi = d.mse_ci95
        now = float((hi - lo) / d.mse) if d.mse > 0 else math.nan
        out.append(Plan(name=d.name, scene=d.scene, n_pilot=int(a.size), cv=cv, width=float(width), width_now=now,
                        n_for_width=runs_for_width(a, width=width, draws=min(draws, 400), seed=seed),
                        ratio=float(ratio), against=None if other is None else other.name,
                        n_for_power={float(p): runs_for_power(a, b, ratio=ratio, power_wanted=p, draws=draws,
                                                              seed=seed) for p in powers},
                        notes=tuple(notes)))
    return out
