"""Benchmark: the measured coverage of the convergence rates' intervals, and the planner's accuracy.

Synthetic ladders (:mod:`lterror.example_ladder`: three noise components confined to the low, mid
and high frequency bands, falling as T^-0.4, T^-0.7 and T^-1) go through ``lterror.analyze`` and
:func:`lterror.convergence`; every cell prints its rate with the Monte Carlo standard error
sqrt(p (1 - p) / R) of R seeded trials. docs/convergence.md holds the results of a full run.

1. coverage of ``alpha_ci95`` per band and of the total MSE (whose truth is the fit of the known
   expected powers), reference-less, ladder 1, 2, 4, 8, N = 8, 16, 32 (the mean width too:
   it shrinks with N);
2. with a reference and a squared bias falling as T^-0.5 in the low band: the variance part's
   coverage per band and the bias part's (its interval is conditional on the mean's spectrum);
3. time to target for independent Monte Carlo (every component at 1/T): how often the per-second
   T* and the ladder's T* have overlapping intervals, and the per-second interval's coverage of
   the true T*;
4. the planner: N predicted for a 10 % mse interval from pilots of 200 runs (chi-square m_n,
   k = 8) against the N at which the bootstrap-t interval is 10 % wide in simulation.

    .venv/bin/python benchmarks/convergence.py              # 500 trials per cell (about 15 min on 2 cores)
    .venv/bin/python benchmarks/convergence.py --trials 50  # a quick look
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"))

MULTIPLES = (1, 2, 4, 8)
RESAMPLES = 1000


def _rate(hits: float, total: int) -> str:
    p = hits / total
    return f"{p:.3f} ± {math.sqrt(max(p * (1 - p), 1e-12) / total):.3f}"


def _true_mse_alpha(rates: dict, times) -> float:
    """The least-squares alpha of the total pixel variance sum_b T^-alpha_b over the ladder's T
    (what the MSE's fit estimates: a sum of power laws is not one)."""
    from lterror.convergence import fit_rate

    p = np.array([[sum(t ** -a for a in rates.values())] for t in times])
    return float(fit_rate(np.array(times), p)[1][0])


def _trial_rates(args) -> dict:
    """One reference-less ladder: per band (and mse) whether the truth is covered, and the width."""
    seed, n = args
    import lterror
    from lterror.example_ladder import LADDER_RATES, ladder_descriptors

    warnings.simplefilter("ignore")
    ds = ladder_descriptors(multiples=MULTIPLES, n=n, seed=seed)
    fit = lterror.convergence(ds, resamples=RESAMPLES, seed=seed).fits[0]
    truth = dict(LADDER_RATES, mse=_true_mse_alpha(LADDER_RATES, [float(m) for m in MULTIPLES]))
    out = {}
    for band in ("low", "mid", "high", "mse"):
        f = fit.mse if band == "mse" else fit.bands[band]
        lo, hi = f.alpha_ci95 if f.alpha_ci95 is not None else (np.nan, np.nan)
        out[band] = (bool(lo <= truth[band] <= hi), hi - lo, f.alpha - truth[band])
    return out


def _trial_parts(seed: int) -> dict:
    """With a reference and a low-band squared bias at T^-0.5: coverage of the parts' intervals."""
    import lterror
    from lterror.example_ladder import LADDER_RATES, ladder_descriptors

    warnings.simplefilter("ignore")
    ds = ladder_descriptors(multiples=MULTIPLES, n=16, seed=seed, reference=True, bias=0.5, bias_alpha=0.5)
    fit = lterror.convergence(ds, resamples=RESAMPLES, seed=seed).fits[0]
    out = {}
    for band in ("low", "mid", "high"):
        f = fit.parts["variance"][band]
        out[f"variance {band}"] = f.alpha_ci95 is not None and f.alpha_ci95[0] <= LADDER_RATES[band] <= f.alpha_ci95[1]
    f = fit.parts["bias2"]["low"]
    out["bias2 low"] = f.alpha_ci95 is not None and f.alpha_ci95[0] <= 0.5 <= f.alpha_ci95[1]
    return out


def _trial_target(seed: int) -> dict:
    """Independent MC (every component 1/T, pixel variance 3 / T): T* per second and from the ladder."""
    from lterror.example_ladder import ladder_descriptors
    from lterror.target import time_to_target

    warnings.simplefilter("ignore")
    rates = {"low": 1.0, "mid": 1.0, "high": 1.0}
    ds = ladder_descriptors(multiples=MULTIPLES, n=16, seed=seed, reference=True, rates=rates)
    target = 0.25  # RMSE: true T* = 3 / 0.25**2 = 48 s, outside the ladder (1-8 s): extrapolated
    ladder = time_to_target(ds, target_rmse=target, resamples=RESAMPLES, seed=seed)[0]
    per_second = time_to_target(ds[:1], target_rmse=target)[0]
    true_t = 3.0 / target ** 2
    (a, b), (c, d) = ladder.seconds_ci95, per_second.seconds_ci95
    return {"overlap": max(a, c) <= min(b, d), "per-second covers": c <= true_t <= d,
            "ladder covers": a <= true_t <= b}


def _trial_plan(seed: int) -> float:
    """Predicted N / simulated N for a 10 % interval width (chi-square k = 8 per-run mse)."""
    from lterror.plan import runs_for_width

    rng = np.random.default_rng(seed)
    pilot = rng.chisquare(8, 200) / 8
    return runs_for_width(pilot, width=0.10, draws=200, seed=seed) / SIMULATED_N


#: the N whose bootstrap-t mse interval is 10 % wide on average for chi-square k = 8 m_n
#: (measured by simulated_n below; 400 ensembles per N)
SIMULATED_N = 385


def simulated_n(width: float = 0.10, k: int = 8, trials: int = 400) -> int:
    from lterror.stats import mean_interval

    def mean_width(n: int) -> float:
        r = np.random.default_rng(12345)
        w = []
        for _ in range(trials):
            x = r.chisquare(k, n) / k
            lo, hi = mean_interval(x, resamples=1000)
            w.append((hi - lo) / x.mean())
        return float(np.mean(w))

    lo, hi = 200, 800
    while hi - lo > 5:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if mean_width(mid) <= width else (mid, hi)
    return hi


def table_rates(pool, r: int) -> None:
    from lterror.example_ladder import LADDER_RATES

    print(f"1. coverage of alpha_ci95 (reference-less, ladder {MULTIPLES}, {RESAMPLES} resamples), R = {r}")
    print("| N | band | true alpha | coverage | mean width | mean error of alpha |\n|---|---|---|---|---|---|")
    truth = dict(LADDER_RATES, mse=_true_mse_alpha(LADDER_RATES, [float(m) for m in MULTIPLES]))
    for n in (8, 16, 32):
        res = list(pool.map(_trial_rates, [(seed, n) for seed in range(r)], chunksize=4))
        for band in ("low", "mid", "high", "mse"):
            hits = sum(x[band][0] for x in res)
            width = np.nanmean([x[band][1] for x in res])
            err = np.mean([x[band][2] for x in res])
            print(f"| {n} | {band} | {truth[band]:.3f} | {_rate(hits, r)} | {width:.3f} | {err:+.3f} |")


def table_parts(pool, r: int) -> None:
    print(f"\n2. with a reference and a squared bias (T^-0.5, low band), N = 16, R = {r}")
    res = list(pool.map(_trial_parts, range(r), chunksize=4))
    print("| part | coverage |\n|---|---|")
    for key in res[0]:
        print(f"| {key} | {_rate(sum(x[key] for x in res), r)} |")


def table_target(pool, r: int) -> None:
    print(f"\n3. time to target, independent MC (all 1/T), N = 16, target RMSE 0.25 (true T* 48 s), R = {r}")
    res = list(pool.map(_trial_target, range(r), chunksize=4))
    print("| check | rate |\n|---|---|")
    for key in res[0]:
        print(f"| {key} | {_rate(sum(x[key] for x in res), r)} |")


def table_plan(pool, r: int) -> None:
    r = min(r, 200)
    print(f"\n4. plan: predicted N / simulated N ({SIMULATED_N}) for a 10 % mse interval, pilots of 200, R = {r}")
    ratios = np.array(list(pool.map(_trial_plan, range(r))))
    print(f"median {np.median(ratios):.3f}, 5-95 % {np.quantile(ratios, 0.05):.3f}-{np.quantile(ratios, 0.95):.3f}, "
          f"share within 25 %: {_rate(int(np.sum(np.abs(ratios - 1) <= 0.25)), ratios.size)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=500)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--tables", default="1,2,3,4", help="which tables, e.g. 3 or 1,2")
    ap.add_argument("--simulate-n", action="store_true", help="measure SIMULATED_N again")
    args = ap.parse_args()
    t0 = time.perf_counter()
    tables = {int(x) for x in args.tables.split(",")}
    with ProcessPoolExecutor(args.workers) as pool:
        for k, table in ((1, table_rates), (2, table_parts), (3, table_target), (4, table_plan)):
            if k in tables:
                table(pool, args.trials)
    if args.simulate_n:
        print(f"\nsimulated N for a 10 % width: {simulated_n()}")
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
