"""Benchmark: the measured coverage and error rates of every interval and verdict lterror prints.

Per-run MSEs m_n are drawn from known distributions (the truth is known), fed through lterror's
interval and comparison functions, and counted. Every cell prints its rate with the Monte Carlo
standard error sqrt(p (1 - p) / R) of R replicates. The "old" columns are the methods of lterror
0.1 (BCa intervals; ratio intervals against the data's best at Bonferroni levels), computed on the
same replicates as the new ones, so a cell's difference is the method's, not the draw's.

Tables (docs/statistics.md holds the results of a full run):

1. coverage of ``mse_ci95`` for the mean: normal (mean 1, sd 0.25), lognormal sigma 0.5 / 1 / 1.5,
   Pareto alpha 2.5 / 1.8, N 5 ... 400; with the share of misses where the truth lies above;
2. coverage of the equal-time ratio interval, heavy-tailed against light-tailed algorithms;
3. a reference-less cell from the example model (m_n dependent through the mean of the runs);
4. the family-wise rate: K identical algorithms on a scene, the chance of at least one "lower
   error" verdict (stated: 0.05);
5. power: one algorithm at true ratio 0.75, the chance that it is found lowest;
6. the heavy-tail flag: false alarms (lognormal) and detections (Pareto alpha 1.8);
7. bias2_ci95 on the example model, unbiased and offset, and the 'bias significant' rate;
8. ese_mean_ci95 per frequency on the example model;
9. the refusal of ensembles that share runs (``check_independent``): false refusals of
   independent ensembles (also 4x4 pixels at 1 spp stored as half floats, where ties are likeliest)
   and detections of ensembles that share 2 runs, half their runs, or all of them.

    .venv/bin/python benchmarks/coverage.py              # the full tables (about 20 min on 2 cores)
    .venv/bin/python benchmarks/coverage.py --quick      # 200 replicates, a subset (about 1 min)
    .venv/bin/python benchmarks/coverage.py --table shared --replicates 2000   # one table
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import zlib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"))

DISTRIBUTIONS = ("normal", "lognormal 0.5", "lognormal 1", "lognormal 1.5", "pareto 2.5", "pareto 1.8")
SIZES = (5, 10, 20, 48, 100, 400)
CONFIDENCE = 0.95


def draw(kind: str, rng: np.random.Generator, n: int, scale: float = 1.0) -> np.ndarray:
    """n values of the named distribution, scaled so that the mean is ``scale``."""
    family, *par = kind.split()
    if family == "normal":
        return scale * rng.normal(1.0, 0.25, n)
    p = float(par[0])
    if family == "lognormal":
        return scale * rng.lognormal(-p * p / 2.0, p, n)  # mean 1
    if family == "pareto":
        return scale * (rng.pareto(p, n) + 1.0) * (p - 1.0) / p  # mean 1
    raise ValueError(kind)


def _rate(hits: int, total: int) -> str:
    p = hits / total
    return f"{p:.3f} ± {math.sqrt(max(p * (1 - p), 1e-12) / total):.3f}"


# -- the methods of lterror 0.1, for the "old" columns --------------------------------------------

def old_mean_interval(x, seed):
    from lterror.stats import bca_interval

    _, lo, hi = bca_interval([x], lambda m: m, confidence=CONFIDENCE, resamples=9999, seed=seed)
    return lo, hi


def old_ratio_interval(a, b, confidence, seed):
    from lterror.stats import bca_interval

    return bca_interval([a, b], np.divide, confidence=confidence, resamples=4000, seed=seed)


def old_verdicts(samples, seed) -> list[tuple[int, int]]:
    """(better, worse) pairs declared by lterror 0.1: the best against each other, Bonferroni."""
    means = [s.mean() for s in samples]
    best = int(np.argmin(means))
    each = 1 - (1 - CONFIDENCE) / max(1, len(samples) - 1)
    found = []
    for i, s in enumerate(samples):
        if i != best and old_ratio_interval(samples[best], s, each, seed)[2] < 1:
            found.append((best, i))
    return found


def new_verdicts(samples, seed) -> list[tuple[int, int]]:
    from lterror.stats import simultaneous_ratio_intervals

    _, _, high, _ = simultaneous_ratio_intervals(samples, confidence=CONFIDENCE, seed=seed)
    k = len(samples)
    return [(i, j) for i in range(k) for j in range(k) if i != j and high[i, j] < 1]


# -- cells --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Cell:
    table: str
    kind: str
    n: int
    replicates: int
    k: int = 1
    seed: int = 0


def run_cell(cell: Cell) -> tuple[Cell, dict]:
    from lterror.stats import mean_interval, simultaneous_ratio_intervals, tail_index

    rng = np.random.default_rng([cell.seed, cell.n, cell.k, zlib.crc32(f"{cell.table}/{cell.kind}".encode())])
    R = cell.replicates
    out: dict = {}
    t0 = time.perf_counter()
    if cell.table == "mean":
        hits = {"old": 0, "new": 0}
        above = {"old": 0, "new": 0}
        width = {"old": [], "new": []}
        for r in range(R):
            x = draw(cell.kind, rng, cell.n)
            for name, (lo, hi) in (("old", old_mean_interval(x, r)), ("new", mean_interval(x, seed=r))):
                hits[name] += lo <= 1.0 <= hi
                above[name] += hi < 1.0
                width[name].append(hi - lo)
        out = {m: (hits[m], above[m], float(np.median(width[m]))) for m in hits}
    elif cell.table == "ratio":
        heavy, light = cell.kind.split(" vs ")
        hits = {"old": 0, "new": 0}
        for r in range(R):
            a, b = draw(heavy, rng, cell.n), draw(light, rng, cell.n, 2.0)  # true ratio 0.5
            _, lo, hi = old_ratio_interval(a, b, CONFIDENCE, r)
            hits["old"] += lo <= 0.5 <= hi
            _, lo_n, hi_n, _ = simultaneous_ratio_intervals([a, b], confidence=CONFIDENCE, seed=r)
            hits["new"] += lo_n[0, 1] <= 0.5 <= hi_n[0, 1]
        out = hits
    elif cell.table == "fwer":
        wrong = {"old": 0, "new": 0}
        for r in range(R):
            xs = [draw(cell.kind, rng, cell.n) for _ in range(cell.k)]
            wrong["old"] += bool(old_verdicts(xs, r))
            wrong["new"] += bool(new_verdicts(xs, r))
        out = wrong
    elif cell.table == "power":
        found = {"old": 0, "new": 0, "bonferroni": 0}
        pairs = cell.k * (cell.k - 1) // 2
        for r in range(R):
            xs = [draw(cell.kind, rng, cell.n, 0.75)] + [draw(cell.kind, rng, cell.n) for _ in range(cell.k - 1)]
            found["old"] += len([v for v in old_verdicts(xs, r) if v[0] == 0]) == cell.k - 1
            found["new"] += len([v for v in new_verdicts(xs, r) if v[0] == 0]) == cell.k - 1
            # Bonferroni over all pairs with the same bootstrap-t pair intervals
            ok = True
            for j in range(1, cell.k):
                _, _, hi, _ = simultaneous_ratio_intervals([xs[0], xs[j]], confidence=1 - (1 - CONFIDENCE) / pairs,
                                                           seed=r)
                ok &= bool(hi[0, 1] < 1)
            found["bonferroni"] += ok
        out = found
    elif cell.table == "tail":
        flagged = 0
        for _ in range(R):
            t = tail_index(draw(cell.kind, rng, cell.n))
            flagged += bool(t is not None and t.heavy)
        out = {"flagged": flagged}
    elif cell.table == "refless":
        out = _refless_cell(cell, rng)
    elif cell.table == "bias":
        out = _bias_cell(cell, rng)
    elif cell.table == "band":
        out = _band_cell(cell, rng)
    elif cell.table == "shared":
        out = _shared_cell(cell, rng)
    out["seconds"] = time.perf_counter() - t0
    return cell, out


def _refless_cell(cell: Cell, rng) -> dict:
    """The example model (white noise, blotches, fireflies) at 16x16, analysed without a reference:
    the m_n are then dependent through the mean of the runs, and mse is low by (N - 1) / N. Counts
    how often mse_ci95 covers the expectation of that mse, and how often mse * N / (N - 1) with the
    interval scaled alike covers the true per-second mse."""
    from lterror.example import ExampleModel

    model = ExampleModel(**_MODEL16)
    hits = {"old E[mse]": 0, "new E[mse]": 0, "new corrected": 0}
    for r in range(cell.replicates):
        d = _analyze_model(model, rng, cell.n)
        truth = model.expected_mse(d.time_per_sample)
        expected = truth * (cell.n - 1) / cell.n  # equal budgets (METHOD.md section 4)
        lo, hi = old_mean_interval(d.mse_per_run, r)
        hits["old E[mse]"] += lo <= expected <= hi
        lo, hi = d.mse_ci95
        hits["new E[mse]"] += lo <= expected <= hi
        lo, hi = d.mse_corrected_ci95
        hits["new corrected"] += lo <= truth <= hi
    return hits


_MODEL16 = dict(width=16, height=16)


def _analyze_model(model, rng, n: int, *, offset: float = 0.0, reference=None):
    """One ensemble of n example-model runs at 4 spp (each pixel offset by ``offset``), analysed."""
    import lterror

    seeds = rng.integers(0, 2**31, n)
    runs = [model.sample(int(s), 4) + offset for s in seeds]
    secs = [model.run_seconds(int(s), 4) for s in seeds]
    return lterror.analyze(runs, reference=reference, spp=4, seconds=secs, workers=1)


def _bias_cell(cell: Cell, rng) -> dict:
    """bias2_ci95 against the true mean as reference: runs unbiased (``k`` = 0) or offset by
    ``k / 100`` in every pixel and channel (true bias2 = (k / 100)**2 in luminance, absolute)."""
    from lterror.example import ExampleModel

    model = ExampleModel(**_MODEL16)
    offset = cell.k / 100.0
    covered = significant = 0
    for _ in range(cell.replicates):
        d = _analyze_model(model, rng, cell.n, offset=offset, reference=model.mean_image())
        lo, hi = d.bias2_ci95
        covered += lo <= offset ** 2 <= hi
        significant += bool(d.bias_significant)
    return {"covered": covered, "significant": significant}


def _band_cell(cell: Cell, rng) -> dict:
    """ese_mean_ci95 per frequency against the expected spectrum of the example model (the true
    mean as reference), estimated from a pool of 10 x 400 runs (its relative standard error, the
    largest over the bins, is printed)."""
    from lterror.example import ExampleModel

    model = ExampleModel(**_MODEL16)
    ref = model.mean_image()
    pool = np.stack([_analyze_model(model, rng, 400, reference=ref).ese_mean for _ in range(10)])
    truth = pool.mean(axis=0)
    truth_rel_se = float(np.max(pool.std(axis=0, ddof=1) / np.sqrt(len(pool)) / truth))
    hits = np.zeros_like(truth)
    for _ in range(cell.replicates):
        lo, hi = _analyze_model(model, rng, cell.n, reference=ref).ese_mean_ci95
        hits += (lo <= truth) & (truth <= hi)
    cov = hits / cell.replicates
    return {"mean": float(cov.mean()), "min": float(cov.min()), "truth_rel_se": truth_rel_se, "bins": truth.size}


#: the cases of the shared-runs refusal: (runs both ensembles share, reference?, tiny half-float runs?)
SHARED_CASES = {"independent, reference": (0, True, False), "independent, reference-less": (0, False, False),
                "independent, 4x4 half 1 spp, reference": (0, True, True),
                "independent, 4x4 half 1 spp, reference-less": (0, False, True),
                "2 shared, reference": (2, True, False), "half shared, reference": (-2, True, False),
                "all shared (one ensemble twice), reference-less": (-1, False, False)}


def _shared_cell(cell: Cell, rng) -> dict:
    """Two ensembles of ``n`` example-model runs that share the case's number of runs (-2: half of
    them, -1: all), analysed like two algorithms; counts the refusals of
    :func:`lterror.descriptor.check_independent`."""
    import lterror
    from lterror.descriptor import check_independent
    from lterror.errors import InputError
    from lterror.example import ExampleModel

    share, with_reference, tiny = SHARED_CASES[cell.kind]
    model = ExampleModel(width=4, height=4) if tiny else ExampleModel(**_MODEL16)
    spp = 1 if tiny else 4
    truth = model.mean_image() if with_reference else None
    n = cell.n
    common = {-1: n, -2: n // 2}.get(share, share)
    refused = 0
    for _ in range(cell.replicates):
        seeds = [int(s) for s in rng.choice(2**31, 2 * n - common, replace=False)]
        a, b = seeds[:n], seeds[n - common:]  # b's first ``common`` runs are a's last
        ds = []
        for k, part in enumerate((a, b)):
            runs = [model.sample(s, spp) for s in part]
            if tiny:
                runs = [r.astype(np.float16).astype(np.float32) for r in runs]
            ds.append(lterror.analyze(runs, reference=truth, spp=spp, seconds=[model.run_seconds(s, spp) for s in part],
                                      workers=1, name="AB"[k]))
        try:
            check_independent(ds)
        except InputError:
            refused += 1
    return {"refused": refused, "shared": common}


def cells(quick: bool, replicates: int) -> list[Cell]:
    R = replicates
    if quick:
        return ([Cell("mean", k, n, R) for k in ("normal", "lognormal 1") for n in (10, 48)]
                + [Cell("ratio", "lognormal 1.5 vs normal", 48, R)]
                + [Cell("fwer", "lognormal 0.5", 48, R, k=k) for k in (2, 5)]
                + [Cell("power", "lognormal 0.5", 48, R, k=2)]
                + [Cell("tail", k, 48, R) for k in ("lognormal 0.5", "lognormal 1", "pareto 1.8")]
                + [Cell("refless", "example model", 20, max(50, R // 4))]
                + [Cell("bias", "example model", 20, max(50, R // 4), k=k) for k in (0, 5)]
                + [Cell("band", "example model", 48, max(50, R // 4))]
                + [Cell("shared", k, 20, max(50, R // 4)) for k in SHARED_CASES])
    return ([Cell("mean", k, n, R) for k in DISTRIBUTIONS for n in SIZES]
            + [Cell("mean", k, n, R) for k in ("normal", "lognormal 1") for n in (2, 3, 4)]
            + [Cell("ratio", f"{h} vs {lt}", n, R) for h in ("lognormal 1", "lognormal 1.5", "pareto 2.5")
               for lt in ("normal",) for n in (20, 48, 100)]
            + [Cell("refless", "example model", n, R) for n in (20, 48)]
            + [Cell("bias", "example model", n, R, k=k) for n in (20, 48) for k in (0, 5)]
            + [Cell("band", "example model", n, R) for n in (20, 48)]
            + [Cell("shared", k, n, R) for k in SHARED_CASES for n in (20, 100)]
            + [Cell("fwer", s, 48, 2 * R, k=k) for s in ("lognormal 0.5", "lognormal 1") for k in (2, 3, 5, 8)]
            + [Cell("power", "lognormal 0.5", n, R, k=k) for k in (2, 5) for n in (48, 100)]
            + [Cell("tail", k, n, 4 * R) for k in ("lognormal 0.5", "lognormal 1", "lognormal 1.5", "pareto 2.5",
                                                   "pareto 1.8") for n in (20, 48, 100, 400)])


def report(results: list[tuple[Cell, dict]]) -> None:
    by = {}
    for cell, res in results:
        by.setdefault(cell.table, []).append((cell, res))
    if "mean" in by:
        print("\n### Coverage of mse_ci95 (nominal 0.95); misses with the truth above the interval\n")
        print("| distribution | N | old (BCa) | new (bootstrap-t; Student t below N = 4) | truth above: old / new | "
              "median width: old / new |")
        print("|---|---|---|---|---|---|")
        for c, r in by["mean"]:
            R = c.replicates
            print(f"| {c.kind} | {c.n} | {_rate(r['old'][0], R)} | {_rate(r['new'][0], R)} | "
                  f"{r['old'][1] / R:.3f} / {r['new'][1] / R:.3f} | {r['old'][2]:.3g} / {r['new'][2]:.3g} |")
    if "ratio" in by:
        print("\n### Coverage of the ratio interval (true ratio 0.5, nominal 0.95)\n")
        print("| algorithms | N | old (BCa) | new (bootstrap-t, log scale) |\n|---|---|---|---|")
        for c, r in by["ratio"]:
            print(f"| {c.kind} | {c.n} | {_rate(r['old'], c.replicates)} | {_rate(r['new'], c.replicates)} |")
    if "refless" in by:
        print("\n### Reference-less example model (m_n dependent through the mean)\n")
        print("| N | old covers E[mse] | new covers E[mse] | new, corrected by N/(N-1), covers the true mse |")
        print("|---|---|---|---|")
        for c, r in by["refless"]:
            R = c.replicates
            print(f"| {c.n} | {_rate(r['old E[mse]'], R)} | {_rate(r['new E[mse]'], R)} | "
                  f"{_rate(r['new corrected'], R)} |")
    if "bias" in by:
        print("\n### bias2_ci95 (95 %) with the true mean as reference; runs offset by k / 100 per pixel\n")
        print("| N | offset | covers the true bias2 | 'bias significant' |\n|---|---|---|---|")
        for c, r in by["bias"]:
            R = c.replicates
            print(f"| {c.n} | {c.k / 100:g} | {_rate(r['covered'], R)} | {_rate(r['significant'], R)} |")
    if "band" in by:
        print("\n### ese_mean_ci95 (95 %) per frequency, example model with the true mean as reference\n")
        print("| N | mean coverage over bins | lowest bin | truth's largest relative se |\n|---|---|---|---|")
        for c, r in by["band"]:
            print(f"| {c.n} | {r['mean']:.3f} (± {math.sqrt(0.05 * 0.95 / c.replicates):.3f} per bin) | "
                  f"{r['min']:.3f} | {r['truth_rel_se']:.3f} |")
    if "shared" in by:
        print("\n### Ensembles that share runs: the share of pairs compare refuses\n")
        print("| ensembles (example model) | N each | runs shared | refused |\n|---|---|---|---|")
        for c, r in by["shared"]:
            R = c.replicates
            # none in R: the one-sided 95 % upper bound on the rate is 3 / R (the rule of three)
            rate = _rate(r["refused"], R) if r["refused"] else f"0 of {R} (below {3 / R:.3g} at 95 %)"
            print(f"| {c.kind} | {c.n} | {r['shared']} | {rate} |")
    if "fwer" in by:
        print("\n### Family-wise rate: K identical algorithms, chance of any 'lower error' verdict (stated 0.05)\n")
        print("| distribution | N | K | old (best vs others, Bonferroni) | new (simultaneous, all pairs) |")
        print("|---|---|---|---|---|")
        for c, r in by["fwer"]:
            print(f"| {c.kind} | {c.n} | {c.k} | {_rate(r['old'], c.replicates)} | {_rate(r['new'], c.replicates)} |")
    if "power" in by:
        print("\n### Power: one algorithm at true ratio 0.75, chance that it is found lowest\n")
        print("| distribution | N | K | old | new (simultaneous) | Bonferroni over all pairs |\n|---|---|---|---|---|---|")
        for c, r in by["power"]:
            R = c.replicates
            print(f"| {c.kind} | {c.n} | {c.k} | {_rate(r['old'], R)} | {_rate(r['new'], R)} | "
                  f"{_rate(r['bonferroni'], R)} |")
    if "tail" in by:
        print("\n### The heavy-tail flag (Hill alpha < 2): share of samples flagged\n")
        print("| distribution | N | flagged |\n|---|---|---|")
        for c, r in by["tail"]:
            print(f"| {c.kind} | {c.n} | {_rate(r['flagged'], c.replicates)} |")
    total = sum(r["seconds"] for _, r in results)
    print(f"\n{len(results)} cells, {total:.0f} s of computing")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="200 replicates, a subset of the cells")
    ap.add_argument("--replicates", type=int, default=None, help="replicates per cell (default 1000; quick 200)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--table", action="append", default=None,
                    choices=("mean", "ratio", "refless", "bias", "band", "shared", "fwer", "power", "tail"),
                    help="only this table (repeatable); default all")
    args = ap.parse_args()
    R = args.replicates or (200 if args.quick else 1000)
    todo = [c for c in cells(args.quick, R) if args.table is None or c.table in args.table]
    t0 = time.perf_counter()
    # the slow cells first, so that the pool's two workers finish together
    order = sorted(todo, key=lambda c: -c.n * c.replicates * max(1, c.k))
    with ProcessPoolExecutor(args.workers) as pool:
        done = dict((c, r) for c, r in pool.map(run_cell, order))
    report([(c, done[c]) for c in todo])
    print(f"wall {time.perf_counter() - t0:.0f} s with {args.workers} workers")


if __name__ == "__main__":
    main()
