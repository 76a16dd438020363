"""Coverage of the intervals ``lterror reproduce`` prints, and the false-failure rates of its checks.

Synthetic ensembles of the example model (lterror.example, 32x32, analysed against the model's
true mean, spp 4) with a known truth: each measure's "true" value is taken from a pool of
``--pool`` runs (its Monte Carlo error is printed beside it). For each case, ``--trials`` seeded
ensembles of N runs give an interval each; the share that holds the truth is the coverage, with
its binomial standard error. Then the false-failure rate of the checks that hold a finding to a
threshold under the null: the smaller-N check (four 99.5 % intervals, first 10 of 40 runs), and
the integrand's factor-1.6 band at N = 100, 1000 (10 000 samples per run) over seeds.

Usage::

    python benchmarks/reproduce_measures.py [--trials 400] [--pool 4000] [--runs 40] [--only-gate | --only-checks]

Numbers from a run are in docs/reproduce.md.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

import lterror
from lterror.example import ExampleModel
from lterror.reproduce import checks
from lterror.reproduce.measures import band_power, low_high_ratio, ratio_of_measures, tail_over_mean

SIZE = 32
CASES = {
    "white": ExampleModel(width=SIZE, height=SIZE, white=0.5, lowfreq=0.0),
    "blotchy": ExampleModel(width=SIZE, height=SIZE, white=0.5, lowfreq=0.3),
    "fireflies": ExampleModel(width=SIZE, height=SIZE, white=0.5, lowfreq=0.1, outlier_rate=0.3,
                              outlier_amplitude=300),
}


def ensemble(model: ExampleModel, n: int, seed: int, name: str = "x"):
    runs = [model.sample(seed * 100_000 + i, 4) for i in range(n)]
    secs = [model.run_seconds(seed * 100_000 + i, 4) for i in range(n)]
    return lterror.analyze(runs, reference=model.mean_image(), spp=4, seconds=secs, name=name, workers=1)


def truths(model: ExampleModel, pool: int) -> dict[str, tuple[float, float]]:
    """Each measure's value on a pool of runs, with the standard error of that value (from
    splitting the pool in 8 parts)."""
    d = ensemble(model, pool, seed=999)
    out = {"low_high": low_high_ratio(d, resamples=10).value, "tail": tail_over_mean(d, resamples=10).value,
           "low": band_power(d, "low", resamples=10).value}
    parts = np.array_split(np.arange(pool), 8)
    errs = {}
    for key in out:
        vals = []
        for p in parts:
            sub = _take(d, p)
            vals.append({"low_high": lambda: low_high_ratio(sub, resamples=10).value,
                         "tail": lambda: tail_over_mean(sub, resamples=10).value,
                         "low": lambda: band_power(sub, "low", resamples=10).value}[key]())
        errs[key] = float(np.std(vals, ddof=1) / math.sqrt(len(vals)))
    return {k: (out[k], errs[k]) for k in out}


def _take(d, idx):
    """A descriptor view holding only the runs ``idx`` (what the measures read)."""
    import dataclasses

    runs = [d.runs[i] for i in idx] if d.runs else []
    return dataclasses.replace(d, n=len(idx), ese_runs=d.ese_runs[idx], mse_per_run=d.mse_per_run[idx], runs=runs)


def coverage(args) -> None:
    print(f"coverage of the 95 % intervals, N = {args.runs}, {args.trials} trials per case "
          f"(standard error of a coverage near 0.95: {math.sqrt(0.95 * 0.05 / args.trials):.3f})")
    print(f"{'case':10s} {'measure':9s} {'truth':>9s} {'(se)':>8s} {'coverage':>9s} {'(se)':>6s}")
    for case, model in CASES.items():
        truth = truths(model, args.pool)
        hits = {k: 0 for k in truth}
        for t in range(args.trials):
            d = ensemble(model, args.runs, seed=t + 1)
            got = {"low_high": low_high_ratio(d, seed=t), "tail": tail_over_mean(d, seed=t),
                   "low": band_power(d, "low", seed=t)}
            for k, m in got.items():
                hits[k] += m.interval is not None and m.low <= truth[k][0] <= m.high
        for k in truth:
            c = hits[k] / args.trials
            print(f"{case:10s} {k:9s} {truth[k][0]:9.4g} {truth[k][1]:8.2g} {c:9.3f} "
                  f"{math.sqrt(c * (1 - c) / args.trials):6.3f}", flush=True)
    # the ratio of two independent ensembles' low/high ratios: white against blotchy
    tw, tb = truths(CASES["white"], args.pool)["low_high"][0], truths(CASES["blotchy"], args.pool)["low_high"][0]
    hits = 0
    for t in range(args.trials):
        m = ratio_of_measures(ensemble(CASES["blotchy"], args.runs, seed=5000 + t),
                              ensemble(CASES["white"], args.runs, seed=9000 + t), "low_high", seed=t)
        hits += m.interval is not None and m.low <= tb / tw <= m.high
    c = hits / args.trials
    print(f"{'two':10s} {'ratio':9s} {tb / tw:9.4g} {'':8s} {c:9.3f} {math.sqrt(c * (1 - c) / args.trials):6.3f}")


def false_failures(args) -> None:
    trials = args.trials
    fails = 0
    for t in range(trials):
        full = ensemble(CASES["white"], 40, seed=20_000 + t, name="all")
        small = _take(full, np.arange(10))
        fails += any(f.verdict == checks.FAIL for f in checks.stable_at_small_n("x", small, full))
    p = fails / trials
    print(f"smaller-N check (first 10 of 40, white): false failures {p:.3f} ± {math.sqrt(p * (1 - p) / trials):.3f} "
          f"over {trials} ensembles (nominal <= 0.02)")
    from lterror.report.mse_vs_n import integrand_curves

    seeds = max(50, trials // 4)
    bad = {100: 0, 1000: 0}
    for s in range(seeds):
        c = integrand_curves(runs=1000, samples=10000, seed=10_000 + s)
        for f, n in zip(checks.integrand_proxy("x", c, (100, 1000)), (100, 1000)):
            bad[n] += f.verdict == checks.FAIL
    for n, b in bad.items():
        p = b / seeds
        print(f"integrand band at N = {n}: false failures {p:.3f} ± {math.sqrt(max(p, 1 / seeds) * (1 - p) / seeds):.3f} "
              f"over {seeds} seeds")


def gate(args) -> None:
    """The image-mean test of the mean-agreement gate (report.compare.image_mean_z) under the null:
    two independent unbiased ensembles of N runs; the spread of z (1 if calibrated) and the share
    of |z| > 4.5, reference-less and with the reference, white noise and fireflies."""
    from lterror.report.compare import IMAGE_MEAN_Z, image_mean_z

    for case in ("white", "fireflies"):
        model = CASES[case]
        for with_ref in (True, False):
            zs = []
            for t in range(args.trials):
                a = _ensemble_ref(model, args.runs, 30_000 + t, with_ref, "a")
                b = _ensemble_ref(model, args.runs, 40_000 + t, with_ref, "b")
                zs.append(image_mean_z(a, b))
            z = np.array(zs, dtype=np.float64)
            alarm = float(np.mean(np.abs(z) > IMAGE_MEAN_Z))
            print(f"image-mean gate, {case}, {'reference' if with_ref else 'reference-less'}: sd of z {z.std():.3f}, "
                  f"|z| > {IMAGE_MEAN_Z:g} in {alarm:.4f} of {args.trials} pairs", flush=True)


def _ensemble_ref(model, n, seed, with_ref, name):
    runs = [model.sample(seed * 100_000 + i, 4) for i in range(n)]
    secs = [model.run_seconds(seed * 100_000 + i, 4) for i in range(n)]
    return lterror.analyze(runs, reference=model.mean_image() if with_ref else None, spp=4, seconds=secs, name=name,
                           workers=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=400)
    ap.add_argument("--pool", type=int, default=4000)
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--only-gate", action="store_true", help="only the image-mean gate under the null")
    ap.add_argument("--only-checks", action="store_true",
                    help="only the false-failure rates of the smaller-N check and the integrand band")
    args = ap.parse_args()
    t0 = time.perf_counter()
    if args.only_checks:
        false_failures(args)
    else:
        if not args.only_gate:
            coverage(args)
            false_failures(args)
        gate(args)
    print(f"wall {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
