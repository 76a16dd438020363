"""PT against PSSMLT at equal time on the paper's bottle and bathroom (issue 18, docs/scenes.md).

Reads a study generated from ``benchmarks/paper_scenes.toml`` and analysed by lterror::

    lterror generate benchmarks/paper_scenes.toml --out DIR
    lterror analyze DIR
    python benchmarks/paper_scenes.py DIR [--figures docs/img]

and prints, per scene and algorithm: N, the mean seconds and spp per run, the mse (each ensemble
against the mean of its own runs: reference-less) with its 95 % interval, the ESE's low/high
ratio and its tail over its mean (:mod:`lterror.reproduce.measures`, 95 % bootstrap intervals over
the runs); then, per scene, whether PSSMLT's mean agrees with PT's (the share of pixels whose mean
images differ, :func:`lterror.report.compare.mean_disagreement`: about 5 % by chance (p < 0.05),
above 25 % is the reproduction's gate; and the image means' Welch z from the runs) and PSSMLT's
time-normalised ESE power over PT's in the low, mid and high third of the frequencies (below 1:
PSSMLT has less error there at equal time). With ``--figures`` it writes ``ese-<scene>.png``
through ``lterror plot ese``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np


def _fmt(m) -> str:
    return f"{m.value:.3g} [{m.low:.3g}, {m.high:.3g}]"


def run_means(study: Path, desc) -> np.ndarray:
    from lterror.ensemble import luminance
    from lterror.io.images import read_image

    return np.array([luminance(read_image(study / r["path"]).astype(np.float64)).mean() for r in desc.runs])


def main(argv: list[str] | None = None) -> int:
    from lterror import load
    from lterror.report.compare import mean_disagreement
    from lterror.reproduce.measures import (
        low_high_ratio,
        ratio_of_measures,
        tail_over_mean,
    )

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
            means[name] = run_means(args.study, d)
            print(f"{name:8s} N={d.n} seconds/run={secs.mean():.2f} (sd {secs.std(ddof=1):.2f}) spp={d.mean_spp:.1f} "
                  f"mse={d.mse:.4g} [{d.mse_ci95[0]:.4g}, {d.mse_ci95[1]:.4g}] mse*seconds={d.mse * secs.mean():.4g} "
                  f"low/high={_fmt(low_high_ratio(d))} tail/mean={_fmt(tail_over_mean(d))}")
        if {"pt", "pssmlt"} <= set(descs):
            a, b = means["pt"], means["pssmlt"]
            z = (b.mean() - a.mean()) / np.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))
            share = mean_disagreement(descs["pt"], descs["pssmlt"])
            print(f"agreement: pixels differing {share:.3f} (gate: <= 0.25); image mean "
                  f"pssmlt/pt = {b.mean() / a.mean():.4f}, Welch z = {z:.2f}")
            bands = ", ".join(f"{band} {_fmt(ratio_of_measures(descs['pssmlt'], descs['pt'], band))}"
                              for band in ("low", "mid", "high"))
            print(f"pssmlt/pt time-normalised ESE power: {bands}")
        if args.figures:
            out = args.figures / f"ese-{scene_dir.name}.png"
            descriptors = [str(p) for p in sorted(scene_dir.glob("*.json"))]
            title = f"{scene_dir.name}: PT vs PSSMLT at equal time (LuxCore)"
            subprocess.run([str(Path(sys.executable).with_name("lterror")), "plot", "ese", *descriptors,
                            "--out", str(out), "--title", title, "--ci"], check=True)
            print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
