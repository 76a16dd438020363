"""PT against PSSMLT at equal time on the paper's bottle and bathroom (issue 18, docs/scenes.md).

Reads a study generated from ``benchmarks/paper_scenes.toml`` and analysed by lterror::

    lterror generate benchmarks/paper_scenes.toml --out DIR
    lterror analyze DIR
    python benchmarks/paper_scenes.py DIR [--figures docs/img]

and prints, per scene and algorithm: N, the mean seconds and spp per run, the mse (each ensemble
against the mean of its own runs: reference-less) with its 95 % interval, the ESE's low- and
high-frequency power (the ensemble mean over r in [1, 8] and over the upper half of the bins) and
their ratio; then, per scene, whether PSSMLT's mean agrees with PT's: the share of pixels whose
mean images differ (the report's test, :func:`lterror.report.compare.mean_disagreement`, 5 % by
chance, above 25 % systematic) and the image means' Welch z from the runs. With ``--figures`` it
writes ``ese-<scene>.png`` through ``lterror plot ese``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np


def bands(ese: np.ndarray) -> tuple[float, float]:
    ese = np.asarray(ese, dtype=np.float64)
    return float(ese[1:9].mean()), float(ese[len(ese) // 2:].mean())


def run_means(study: Path, desc) -> np.ndarray:
    from lterror.ensemble import luminance
    from lterror.io.images import read_image

    return np.array([luminance(read_image(study / r["path"]).astype(np.float64)).mean() for r in desc.runs])


def main(argv: list[str] | None = None) -> int:
    from lterror import load
    from lterror.report.compare import mean_disagreement

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path)
    ap.add_argument("--figures", type=Path)
    args = ap.parse_args(argv)
    for scene_dir in sorted((args.study / "descriptors").iterdir()):
        descs = {p.stem: load(p) for p in sorted(scene_dir.glob("*.json"))}
        print(f"== {scene_dir.name}")
        means = {}
        for name, d in descs.items():
            secs = np.array([r["seconds"] for r in d.runs], dtype=np.float64)
            lo, hi = bands(d.ese_mean)
            means[name] = run_means(args.study, d)
            print(f"{name:8s} N={d.n} seconds/run={secs.mean():.2f} (sd {secs.std(ddof=1):.2f}) spp={d.mean_spp:.1f} "
                  f"mse={d.mse:.4g} [{d.mse_ci95[0]:.4g}, {d.mse_ci95[1]:.4g}] mse*seconds={d.mse * secs.mean():.4g} "
                  f"ese_low={lo:.4g} ese_high={hi:.4g} low/high={lo / hi:.3g}")
        if {"pt", "pssmlt"} <= set(descs):
            a, b = means["pt"], means["pssmlt"]
            z = (b.mean() - a.mean()) / np.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))
            share = mean_disagreement(descs["pt"], descs["pssmlt"])
            print(f"agreement: pixels differing {share:.3f} (5 % by chance, > 25 % systematic); image mean "
                  f"pssmlt/pt = {b.mean() / a.mean():.4f}, Welch z = {z:.2f}")
        if args.figures:
            out = args.figures / f"ese-{scene_dir.name}.png"
            subprocess.run([str(Path(sys.executable).with_name("lterror")), "plot", "ese", *map(str, sorted(scene_dir.glob("*.json"))),
                            "--out", str(out), "--title", f"{scene_dir.name}: PT vs PSSMLT at equal time (LuxCore)"],
                           check=True)
            print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
