"""Benchmark: the measured error rates and power of the winner and bias maps (issue 15).

Every cell is a rate over R seeded trials with its Monte Carlo standard error (sqrt(p (1 - p) / R)
for a proportion, sd / sqrt(R) for a mean), next to what the method states:

1. winner map, Gaussian errors, N = 100, 32 x 32: A has half B's variance in the left half and
   double in the right. Per-pixel power (share of pixels found, each half), and the false discovery
   proportion (FDP: wrong-direction discoveries over all discoveries), mean over trials (stated:
   FDR <= 0.05).
2. the same with a null band: A = B in the middle half of the columns, half / double in the outer
   quarters: a true FDP (null pixels found plus wrong directions).
3. global null, Gaussian: A = B everywhere, the share of trials with any discovery (stated <= 0.05).
4. global null on the example model (lterror.example, white noise, blotches and fireflies: heavy
   tails), through the whole analysis with a reference, at firefly rates 0.5 and 5 per run, N = 48
   and 100: the share of trials with any discovery, and of pixels.
5. the same reference-less (each ensemble against its own mean; the runs are then dependent).
6. bias map: an unbiased ensemble of the example model without and with fireflies (any discovery:
   stated <= 0.05) and one with a constant offset in a square (power in the square, FDP outside).
   With fireflies the per-pixel mean is not near-normal: the model subtracts the fireflies'
   expected energy from every pixel, so at the pixels no firefly hit (almost all) the mean of N runs
   lies below the expectation, by more than its standard error: the map reports that, correctly
   for these runs but not as an algorithm's bias.

    .venv/bin/python benchmarks/maps.py             # R = 400 (about 4 min on 2 cores)
    .venv/bin/python benchmarks/maps.py --trials 100
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"))


def _prop(hits, total) -> str:
    p = hits / total
    return f"{p:.4f} ± {math.sqrt(max(p * (1 - p), 1e-12) / total):.4f}"


def _mean(values) -> str:
    v = np.asarray(values, dtype=np.float64)
    return f"{v.mean():.4f} ± {v.std(ddof=1) / math.sqrt(len(v)):.4f}"


def _moments(rng, variance, n):
    e = rng.standard_normal((n, *variance.shape)) * np.sqrt(variance)
    x = e * e
    return x.mean(axis=0), (x * x).mean(axis=0)


def gaussian_trials(trials: int, *, band: bool, null: bool, n: int = 100, size: int = 32):
    """(power left, power right, FDP, any discovery) per trial of the Gaussian winner map."""
    from lterror.maps import winner_from_moments

    va, vb = np.ones((size, size)), np.ones((size, size))
    truth = np.zeros((size, size), dtype=np.int8)
    if not null:
        q = size // 4 if band else size // 2
        va[:, :q], va[:, size - q:] = 0.5, 2.0
        truth[:, :q], truth[:, size - q:] = 1, -1
    out = []
    for t in range(trials):
        rng = np.random.default_rng(10_000 * (1 + band + 2 * null) + t)
        (m2a, m4a), (m2b, m4b) = _moments(rng, va, n), _moments(rng, vb, n)
        w = winner_from_moments(n, m2a, m4a, n, m2b, m4b).winner
        found = w != 0
        false = found & (w != truth)
        left = float(np.mean(w[truth == 1] == 1)) if (truth == 1).any() else math.nan
        right = float(np.mean(w[truth == -1] == -1)) if (truth == -1).any() else math.nan
        out.append((left, right, false.sum() / max(found.sum(), 1), bool(found.any())))
    return np.array(out, dtype=np.float64)


def example_null(trials: int, *, n: int, outliers: float, reference: bool, size: int = 32):
    """(any discovery, share of pixels found) per trial of two independent ensembles of one model."""
    import lterror
    from lterror.example import ExampleModel
    from lterror.maps import winner_map

    model = ExampleModel(width=size, height=size, outlier_rate=outliers)
    truth = model.mean_image() if reference else None
    out = []
    for t in range(trials):
        base = 1_000_000 * (1 + t)
        ds = []
        for k in range(2):
            runs = np.stack([model.sample(base + 10_000 * k + i, 4) for i in range(n)])
            ds.append(lterror.analyze(runs, reference=truth, spp=4, seconds=1.0, name="AB"[k], workers=1, tiles=0))
        w = winner_map(ds[0], ds[1]).winner
        out.append((bool(np.any(w)), float(np.mean(w != 0))))
    return np.array(out, dtype=np.float64)


def bias_trials(trials: int, *, offset: float, outliers: float = 0.0, n: int = 48, size: int = 32):
    """(any discovery, power in the square, FDP outside it) per trial of the bias map."""
    import lterror
    from lterror.example import ExampleModel
    from lterror.maps import bias_map

    model = ExampleModel(width=size, height=size, outlier_rate=outliers)
    truth = model.mean_image()
    square = np.zeros((size, size), dtype=bool)
    square[8:16, 8:16] = True
    out = []
    for t in range(trials):
        runs = np.stack([model.sample(5_000_000 + 1000 * t + i, 4) for i in range(n)])
        runs[:, 8:16, 8:16, :] += offset
        d = lterror.analyze(runs, reference=truth, spp=4, seconds=1.0, workers=1, tiles=0)
        sig = bias_map(d).significant != 0
        false = sig & ~square if offset else sig
        power = float(np.mean(sig[square])) if offset else math.nan
        out.append((bool(sig.any()), power, false.sum() / max(sig.sum(), 1)))
    return np.array(out, dtype=np.float64)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=400)
    args = ap.parse_args(argv)
    r = args.trials
    t0 = time.time()
    print(f"R = {r} trials per cell; rate ± Monte Carlo standard error\n")

    g = gaussian_trials(r, band=False, null=False)
    print("1. winner map, Gaussian, N = 100, 32x32, A half the variance (left) / double (right), FDR 5 %")
    print(f"   power left {_mean(g[:, 0])}, right {_mean(g[:, 1])}; mean FDP {_mean(g[:, 2])} (stated <= 0.05)")
    g = gaussian_trials(r, band=True, null=False)
    print("2. the same with A = B in the middle half")
    print(f"   power left {_mean(g[:, 0])}, right {_mean(g[:, 1])}; mean FDP {_mean(g[:, 2])} (stated <= 0.05)")
    g = gaussian_trials(r, band=False, null=True)
    print("3. global null, Gaussian (A = B)")
    print(f"   any discovery {_prop(g[:, 3].sum(), r)} (stated <= 0.05)")

    print("4./5. global null on the example model (two independent ensembles; heavy-tailed fireflies)")
    for reference in (True, False):
        for n in (48, 100):
            for outliers in (0.5, 5.0):
                e = example_null(max(r // 4, 20), n=n, outliers=outliers, reference=reference)
                print(f"   {'reference' if reference else 'reference-less'}, N = {n}, fireflies {outliers:g}/run: "
                      f"any discovery {_prop(e[:, 0].sum(), len(e))}, pixels {_mean(e[:, 1])} "
                      f"({len(e)} trials)")

    print("6. bias map on the example model, N = 48, 32x32")
    for outliers in (0.0, 0.5):
        b = bias_trials(max(r // 4, 20), offset=0.0, outliers=outliers)
        print(f"   unbiased, fireflies {outliers:g}/run: any discovery {_prop(b[:, 0].sum(), len(b))} (stated <= 0.05) "
              f"({len(b)} trials)")
    b = bias_trials(max(r // 4, 20), offset=0.15)
    print(f"   offset 0.15 in an 8x8 square (about 5 standard errors), no fireflies: power {_mean(b[:, 1])}, "
          f"FDP {_mean(b[:, 2])} (stated <= 0.05)")
    print(f"\n{time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
