"""Cycles' options at equal time, as lterror measures them: PT (blue noise) against path guiding,
the light tree off, the Sobol pattern, and OpenImageDenoise, on ``caustic`` and ``ajar``.

Everything goes through lterror (run it in ``.venv-cycles``): a study file with
``target_seconds`` per run (each algorithm calibrated to the same time), a rendered reference per
scene (the mean of Cycles PT runs at a high budget, whose noise is recorded and corrected for),
``generate`` and ``analyze_study``. Printed per scene and algorithm: seconds per run and spp; the
equal-time MSE ratio to PT with 95 % simultaneous intervals (bootstrap max-t over all pairs,
:func:`lterror.stats.simultaneous_ratio_intervals`, over the per-run MSEs against the reference);
the ESE mean's low/high ratio (mean over r in [1, 8] / mean over the upper half of the bins: 1
for white error, above 1 for error at low frequencies); the SDpp's median and its 99th percentile
over the median (how concentrated the error is); bias^2 against the reference (corrected for the
reference's noise) over the MSE. docs/cycles.md has the tables. Usage::

    .venv-cycles/bin/python benchmarks/cycles_study.py [--runs 32] [--size 64] [--seconds 0.4]
        [--reference-spp 8192] [--reference-runs 4] [--seed 5] [--out DIR]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ALGORITHMS = {
    "pt": "",
    "guiding": "guiding = true\n",
    "no light tree": "light_tree = false\n",
    "sobol": 'sampler = "sobol"\n',
    "oidn": 'denoise = "oidn"\n',
}

STUDY = """
name = "cycles options"
seed = {seed}
runs = {runs}
resolution = [{size}, {size}]
[[scene]]
name = "caustic"
reference = {{ algorithm = "pt", spp = {ref_spp}, runs = {ref_runs} }}
[[scene]]
name = "ajar"
reference = {{ algorithm = "pt", spp = {ref_spp}, runs = {ref_runs} }}
{algorithms}
"""


def low_high_ratio(ese) -> float:
    """Mean of an ESE curve over r in [1, 8] over its mean over the upper half of the bins."""
    ese = np.asarray(ese, dtype=np.float64)
    return float(ese[1:9].mean() / ese[ese.shape[-1] // 2:].mean())


def run(out: Path, *, runs: int, size: int, seconds: float, ref_spp: int, ref_runs: int, seed: int) -> dict:
    from lterror.analysis import analyze_study
    from lterror.runner import generate
    from lterror.stats import simultaneous_ratio_intervals

    algorithms = "".join(f'[[algorithm]]\nname = "{name}"\nrenderer = "cycles"\ntarget_seconds = {seconds}\n{keys}\n'
                         for name, keys in ALGORITHMS.items())
    toml = out / "study.toml"
    toml.write_text(STUDY.format(seed=seed, runs=runs, size=size, ref_spp=ref_spp, ref_runs=ref_runs,
                                 algorithms=algorithms))
    t0 = time.perf_counter()
    summary = generate(toml, out=out / "study", progress=False)
    gen = time.perf_counter() - t0
    if not summary.ok:
        sys.exit(summary.format())
    descs = {(d.scene, d.algorithm): d for d in analyze_study(out / "study")}
    names = list(ALGORITHMS)
    result = {"generate_seconds": gen, "calibrations": summary.calibrations, "scenes": {}}
    for scene in ("caustic", "ajar"):
        ds = [descs[(scene, a)] for a in names]
        ratio, low, high, q = simultaneous_ratio_intervals([d.mse_per_run for d in ds], seed=seed)
        rows = []
        for k, (a, d) in enumerate(zip(names, ds)):
            sd = np.asarray(d.sdpp, dtype=np.float64)
            secs = float(np.mean([r["seconds"] for r in d.runs]))
            b2 = d.bias2_corrected if getattr(d, "bias2_corrected", None) is not None else d.bias2
            rows.append({"algorithm": a, "n": d.n, "seconds": secs, "spp": d.mean_spp,
                         "ratio": ratio[k, 0], "low": low[k, 0], "high": high[k, 0],
                         "ese": low_high_ratio(d.ese_mean), "sdpp_median": float(np.median(sd)),
                         "sdpp_p99": float(np.percentile(sd, 99) / np.median(sd)),
                         "bias_share": float(b2 / d.mse) if b2 is not None else float("nan"),
                         "heavy_tail": d.heavy_tail})
        result["scenes"][scene] = {"rows": rows, "q": q}
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=32)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--seconds", type=float, default=0.4, help="target seconds per run (every algorithm)")
    ap.add_argument("--reference-spp", type=int, default=8192)
    ap.add_argument("--reference-runs", type=int, default=4)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None, help="keep the study here (default: a temporary folder)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        r = run(out, runs=args.runs, size=args.size, seconds=args.seconds, ref_spp=args.reference_spp,
                ref_runs=args.reference_runs, seed=args.seed)
    print(f"generate {r['generate_seconds']:.0f} s; N = {args.runs}, {args.size}x{args.size}, "
          f"target {args.seconds} s per run, reference {args.reference_runs} x {args.reference_spp} spp")
    for scene, s in r["scenes"].items():
        print(f"\n{scene} (simultaneous 95 % intervals, q = {s['q']:.2f})")
        print("| algorithm | s/run | spp | MSE / PT's [95 %] | ESE low/high | SDpp median | SDpp p99/median "
              "| bias^2 / MSE |")
        print("|---|---|---|---|---|---|---|---|")
        for row in s["rows"]:
            tail = " (heavy tail)" if row["heavy_tail"] else ""
            print(f"| {row['algorithm']} | {row['seconds']:.3f} | {row['spp']:.0f} | {row['ratio']:.3g} "
                  f"[{row['low']:.3g}, {row['high']:.3g}]{tail} | {row['ese']:.3g} | {row['sdpp_median']:.3g} "
                  f"| {row['sdpp_p99']:.3g} | {row['bias_share']:.3g} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
