"""PSSMLT's large-step rate as the method sees it: the ESE's low-to-high-frequency ratio.

Reproduces the setup of issue 4's acceptance item: LuxCore ``path`` + ``metropolis`` at
``large_step_rate`` 0.5, 0.05 and 0.0 on a built-in scene (default ``caustic``), 128x128, 14 spp,
N = 19 runs per rate; the runs at 0.05 and 0 after the backend's checked burn-in, which goes on
until LuxCore's cooldown (during which the sampler uses 0.5 whatever was asked) is seen to be over.
Everything goes through lterror itself: a study file, ``generate`` (one thread per run, worker
processes), ``analyze_study``; the ratio is the descriptor's ``ese_mean`` averaged over r in
[1, 8] divided by its mean over the upper half of the bins.

The issue measured 1.9 (0.5), 4.6 (0.05), 12 (0.0) at N = 19. At that N the order of 0.5 and
0.05 is luck (study seed 11 swapped them: 13.7 / 7.09 / 192); with ``--runs 100`` (study seed 4,
generate 2252 s on two cores) the ESE mean gives 3.51 [2.3, 6.15] / 9.96 [7.34, 13.1] / 159 [134,
193] (95 % bootstrap intervals over runs), ratio(0.05) / ratio(0.5) = 2.75 [1.5, 4.68]: the ratio
grows as the rate falls. docs/luxcore.md has the tables. Rate 0.5 runs without a burn-in by
default (``--burnin-05`` adds one). Usage::

    python benchmarks/metropolis_rates.py [--scene caustic] [--size 128] [--depth D] [--spp 14]
        [--runs 19] [--seed 4] [--rates 0.5 0.05 0] [--image-mutation-rate 0.1]
        [--burnin SAMPLES] [--burnin-05] [--out DIR]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RATES = (0.5, 0.05, 0.0)

STUDY = """
name = "metropolis rates"
seed = {seed}
runs = {runs}
resolution = [{size}, {size}]
[[scene]]
name = "{scene}"
{algorithms}
"""

ALGORITHM = """
[[algorithm]]
name = "pssmlt {rate}"
renderer = "luxcore"
integrator = "path"
sampler = "metropolis"
large_step_rate = {rate}
image_mutation_rate = {imr}
{burnin}spp = {spp}
{depth}"""


def low_high_bands(ese: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean power over r in [1, 8] and over the upper half of the bins (last axis: one spectrum
    or one per run)."""
    ese = np.asarray(ese, dtype=np.float64)
    return ese[..., 1:9].mean(axis=-1), ese[..., ese.shape[-1] // 2:].mean(axis=-1)


def low_high_ratio(ese) -> float:
    """Mean of an ESE curve over r in [1, 8] over its mean over the upper half of the bins."""
    low, high = low_high_bands(ese)
    return float(low / high)


def run_images(study: Path, rows) -> np.ndarray:
    """The runs' luminance images, in manifest order."""
    from lterror.ensemble import luminance
    from lterror.io.images import read_image

    return np.array([luminance(read_image(study / r["path"]).astype(np.float64)) for r in rows])


def per_run_spectra(y: np.ndarray) -> np.ndarray:
    """Each run's radially averaged error power spectrum against the runs' mean (METHOD.md 3.3 crop)."""
    from lterror.region import Region
    from lterror.spectrum import radial_operator

    reg = Region.of(*y.shape[1:])
    y = y[:, reg.rows, reg.cols]
    op = radial_operator(reg.height)
    ref = y.mean(axis=0)
    return np.array([op.radial_average(yy - ref) for yy in y])


def bootstrap_log_ratio(spectra: np.ndarray, *, resamples: int = 20000, seed: int = 0) -> np.ndarray:
    """Bootstrap replicates (runs resampled with replacement) of log(low/high) of the spectra's mean.

    The ESE mean's ratio is a ratio of two means over runs, mean(low_i) / mean(high_i), so a
    resample of the runs gives a replicate of it; the reference stays the full ensemble's mean,
    which is a second-order effect at N >= 50.
    """
    low, high = low_high_bands(spectra)
    idx = np.random.default_rng(seed).integers(0, len(low), size=(resamples, len(low)))
    return np.log(low[idx].mean(axis=1) / high[idx].mean(axis=1))


def order_holds_at(images: dict[float, np.ndarray], n: int, *, trials: int = 300, seed: int = 0) -> dict:
    """How often a study with only ``n`` runs per rate would have found the ordering.

    Draws ``trials`` subsets of ``n`` runs per rate (without replacement) from the measured
    ensembles, computes each subset's ESE-mean ratio against the subset's own mean, as a study of
    that size would, and counts how often the ratio grows from each rate to the next lower one.
    (Subsets of a pool of N overlap, so the shares are optimistic as ``n`` nears N.)
    """
    rng = np.random.default_rng(seed)
    rates = sorted(images, reverse=True)
    pairs = list(zip(rates, rates[1:]))
    wins = dict.fromkeys(pairs, 0)
    all_in_order = 0
    for _ in range(trials):
        r = {rate: low_high_ratio(per_run_spectra(y[rng.choice(len(y), n, replace=False)]).mean(axis=0))
             for rate, y in images.items()}
        ok = [r[b] > r[a] for a, b in pairs]
        for pair, good in zip(pairs, ok):
            wins[pair] += good
        all_in_order += all(ok)
    return {"pairs": {pair: w / trials for pair, w in wins.items()}, "all": all_in_order / trials}


def per_run_ratios(y: np.ndarray) -> np.ndarray:
    """Each run's own low/high ratio: its radially averaged error spectrum against the runs' mean.

    The ESE mean is a mean over runs of the spectra, so one stuck chain (a bright blotch) can set
    it; the median over runs of each run's own ratio is not set by that run's own spectrum. It is
    still moved by it: the reference is the runs' mean, so a stuck run's blotch is in every run's
    error (which is why the ``stuck`` count is printed too).
    """
    return np.array([low_high_ratio(a) for a in per_run_spectra(y)])


def run_study(out: Path, *, scene: str, size: int, spp: int, runs: int, burnin: int | None,
              burnin_05: bool = False, depth: int | None = None, seed: int = 4,
              image_mutation_rate: float = 0.1, rates=RATES) -> dict[float, dict]:
    """Generate and analyse the three-rate study in ``out``; returns per rate the ratio and more."""
    from lterror.analysis import analyze_study
    from lterror.manifest import Manifest
    from lterror.runner import generate

    # rate 0.5 is LuxCore's cooldown rate: in effect from the first sample, so it may skip the burn-in
    def burnin_key(rate):
        if rate == 0.5 and not burnin_05:
            return "burnin_samples = 0\n"
        return "" if burnin is None else f"burnin_samples = {burnin}\n"  # None: the backend's default

    algorithms = "".join(ALGORITHM.format(rate=r, burnin=burnin_key(r), spp=spp, imr=image_mutation_rate,
                                          depth="" if depth is None else f"max_depth = {depth}\n")
                         for r in rates)
    toml = out / "study.toml"
    toml.write_text(STUDY.format(runs=runs, size=size, scene=scene, algorithms=algorithms, seed=seed))
    t0 = time.perf_counter()
    summary = generate(toml, out=out / "study", progress=False)
    gen_seconds = time.perf_counter() - t0
    if not summary.ok:
        sys.exit(summary.format())
    descs = {d.algorithm: d for d in analyze_study(out / "study")}
    manifest = Manifest(out / "study")
    result, images = {}, {}
    for rate in rates:
        d = descs[f"pssmlt {rate}"]
        rows = manifest.runs(algorithm=f"pssmlt {rate}")
        head = np.nanmean(np.asarray(d.ese_bands)[2:4], axis=0)  # G3, G4: the 20-80 % runs
        y = run_images(out / "study", rows)
        spectra = per_run_spectra(y)
        images[rate] = y
        boot = bootstrap_log_ratio(spectra, seed=int(rate * 1000))
        result[rate] = {"ratio": low_high_ratio(d.ese_mean), "head": low_high_ratio(head),
                        "median": float(np.median(per_run_ratios(y))),
                        "boot": boot, "ci": tuple(np.exp(np.percentile(boot, [2.5, 97.5]))),
                        # a stuck chain: the run's image mean more than twice the median run's
                        "stuck": int((y.mean(axis=(1, 2)) > 2 * np.median(y.mean(axis=(1, 2)))).sum()),
                        "rmse": d.rmse, "n": d.n,
                        "mean": float(d.mean_image.mean()), "seconds": float(np.mean([r["seconds"] for r in rows])),
                        "spp": d.mean_spp,
                        "burnin": float(np.mean([r["extra"].get("burnin_spp", 0.0) for r in rows])) * size * size}
    manifest.close()
    result["generate_seconds"] = gen_seconds
    result["images"] = images
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="caustic")
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--spp", type=int, default=14)
    ap.add_argument("--runs", type=int, default=19)
    ap.add_argument("--burnin", type=int, default=None, help="minimum burn-in samples per run (default: the "
                    "backend's, 1.05 M; its cooldown check extends it until the cooldown is over)")
    ap.add_argument("--depth", type=int, default=None, help="max_depth (default: the scene's)")
    ap.add_argument("--seed", type=int, default=4, help="the study's seed")
    ap.add_argument("--rates", type=float, nargs="+", default=list(RATES), help="large-step rates (default 0.5 0.05 0)")
    ap.add_argument("--image-mutation-rate", type=float, default=0.1,
                    help="LuxCore's image_mutation_rate: the largest image-plane step of a small mutation, "
                    "as a fraction of the image (default 0.1, LuxCore's)")
    ap.add_argument("--burnin-05", action="store_true", help="burn in the rate-0.5 runs too (same rate, "
                    "other start state; costs a burn-in per run)")
    ap.add_argument("--subsample", type=int, nargs="*", default=[], metavar="N",
                    help="also report how often studies of these smaller N would find the ordering "
                    "(random subsets of the runs)")
    ap.add_argument("--out", type=Path, default=None, help="keep the study here (default: a temp dir)")
    args = ap.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        res = run_study(out, scene=args.scene, size=args.size, spp=args.spp, runs=args.runs, burnin=args.burnin,
                      burnin_05=args.burnin_05, depth=args.depth, seed=args.seed,
                      image_mutation_rate=args.image_mutation_rate, rates=tuple(args.rates))
    print(f"{args.scene} {args.size}x{args.size}, depth {args.depth or 'scene'}, {args.spp} spp, N = {args.runs}, "
          f"image_mutation_rate {args.image_mutation_rate}, study seed {args.seed}, burn-in >= "
          f"{args.burnin or 1_050_000} samples (checked); generate {res['generate_seconds']:.0f} s")
    print("low/high: ESE mean, head band (G3+G4, 20-80 %), median over runs of each run's own ratio")
    print("stuck: runs whose image mean is more than twice the median run's")
    print(f"{'rate':>6} {'mean':>7} {'head':>7} {'median':>7} {'stuck':>5} {'rmse/s':>8} {'image':>8} {'s/run':>6} {'burn-in':>8}")
    for rate in args.rates:
        r = res[rate]
        print(f"{rate:>6} {r['ratio']:>7.3g} {r['head']:>7.3g} {r['median']:>7.3g} {r['stuck']:>5} {r['rmse']:>8.3g} "
              f"{r['mean']:>8.4g} {r['seconds']:>6.2f} {r['burnin'] / 1e6:>7.2f}M")
    print("ESE-mean ratio, 95 % bootstrap interval over runs (20000 resamples):")
    for rate in args.rates:
        lo, hi = res[rate]["ci"]
        print(f"{rate:>6} {res[rate]['ratio']:>7.3g}  [{lo:.3g}, {hi:.3g}]")
    # pairwise: the fraction of replicate pairs in which the lower rate's ratio is the higher one
    rates = sorted(args.rates, reverse=True)
    for a, b in zip(rates, rates[1:]):
        diff = res[b]["boot"] - res[a]["boot"]
        lo, hi = np.exp(np.percentile(diff, [2.5, 97.5]))
        print(f"ratio({b}) / ratio({a}): {np.exp(np.median(diff)):.3g}, 95 % interval [{lo:.3g}, {hi:.3g}], "
              f"share of replicates with ratio({b}) <= ratio({a}): {np.mean(diff <= 0):.4f}")
    for n in args.subsample:
        if not 2 <= n <= args.runs:
            sys.exit(f"--subsample {n}: needs 2 <= N <= --runs ({args.runs})")
        got = order_holds_at(res["images"], n)
        print(f"N = {n} (300 subsets): " + ", ".join(f"ratio({b}) > ratio({a}) in {share:.2f}"
                                                      for (a, b), share in got["pairs"].items())
              + f"; all in order in {got['all']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
