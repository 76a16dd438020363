"""Throughput of `lterror generate` against the two obvious alternatives, in one run.

1. bare ``mi.render`` calls in one Python process (all threads, scene loaded once, no EXR, no
   manifest): lterror's overhead, goal at most 3 % with start-up counted; and (issue 13) its
   *marginal* time per run, from two study sizes (``--small-runs`` and ``--runs``), at most 1.05x
   the bare loop's, with a start-up (the intercept) of at most 3 s;
2. one process per run (the ``mitsuba`` command, as the paper's authors' generator started
   Mitsuba 0.5 once per run): goal lterror at least 2x faster.

Same scene (built-in ``cornell``), resolution (128x128), budget (``--spp``), integrator (path).
Usage: ``python benchmarks/generate.py [--runs 64] [--small-runs 16] [--spp 4] [--cli-runs 12]``.
Prints runs per second.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RES = (128, 128)
SPP = 4  # --spp

STUDY = """
name = "bench"
seed = 1
runs = {runs}
resolution = [{w}, {h}]
[[scene]]
name = "cornell"
[[algorithm]]
name = "pt"
renderer = "mitsuba"
integrator = "path"
spp = {spp}
"""


def bench_lterror(root: Path, runs: int) -> float:
    """Runs per second of ``generate`` (in this process; its workers are started inside)."""
    return runs / lterror_seconds(root, runs)


def lterror_seconds(root: Path, runs: int) -> float:
    from lterror.runner import generate

    root.mkdir(parents=True, exist_ok=True)
    toml = root / "study.toml"
    toml.write_text(STUDY.format(runs=runs, w=RES[0], h=RES[1], spp=SPP))
    t0 = time.perf_counter()
    summary = generate(toml, out=root / "study", progress=False)
    wall = time.perf_counter() - t0
    assert summary.ok, summary.format()
    return wall


def bench_bare(runs: int) -> float:
    """One process, the scene loaded once, mi.render in a loop with all of Dr.Jit's threads."""
    import numpy as np

    from lterror.render.mitsuba import _mitsuba, mitsuba_dict, select_variant
    from lterror.scenes import builtin_scene

    select_variant("auto")
    mi, dr = _mitsuba()
    scene = mi.load_dict(mitsuba_dict(builtin_scene("cornell"), spp=SPP, resolution=RES))
    np.array(mi.render(scene, seed=0, spp=SPP))  # JIT warm-up, as lterror's workers do
    t0 = time.perf_counter()
    for seed in range(1, runs + 1):
        np.array(mi.render(scene, seed=seed, spp=SPP))
    return runs / (time.perf_counter() - t0)


def bench_startup(root: Path) -> float:
    """Wall time of a Python process that imports Mitsuba and loads the scene once."""
    code = ("from lterror.render.mitsuba import _mitsuba, mitsuba_dict, select_variant;"
            "from lterror.scenes import builtin_scene; select_variant('auto'); mi, dr = _mitsuba();"
            f"mi.load_dict(mitsuba_dict(builtin_scene('cornell'), spp={SPP}, resolution={RES}))")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
    return time.perf_counter() - t0


def bench_process_per_run(root: Path, runs: int) -> float:
    from lterror.render.mitsuba import write_mitsuba_xml
    from lterror.scenes import builtin_scene

    xml = write_mitsuba_xml(builtin_scene("cornell"), root / "cornell.xml", spp=SPP, resolution=RES)
    exe = str(Path(sys.executable).with_name("mitsuba"))
    t0 = time.perf_counter()
    for seed in range(runs):
        subprocess.run([exe, "-D", f"spp={SPP}", "-D", f"seed={seed}", "-o", str(root / f"r{seed}.exr"), str(xml)],
                       check=True, capture_output=True)
    return runs / (time.perf_counter() - t0)


def main() -> None:
    global SPP
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=64)
    ap.add_argument("--small-runs", type=int, default=16,
                    help="the smaller study of the marginal time per run (the larger is --runs)")
    ap.add_argument("--spp", type=int, default=SPP)
    ap.add_argument("--cli-runs", type=int, default=12)
    ap.add_argument("--repeat", type=int, default=3,
                    help="alternate the contenders this many times and keep each one's best (damps the noise of a shared VM)")
    args = ap.parse_args()
    SPP = args.spp
    lts, bares, startups, smalls = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for k in range(args.repeat):
            lts.append(bench_lterror(root / str(k), args.runs))
            smalls.append(lterror_seconds(root / f"small{k}", args.small_runs))
            bares.append(bench_bare(args.runs))
            startups.append(bench_startup(root))
        per_proc = bench_process_per_run(root, args.cli_runs)
    lt, bare, startup = max(lts), max(bares), min(startups)
    large, small = args.runs / lt, min(smalls)
    marginal = (large - small) / (args.runs - args.small_runs)
    intercept = small - args.small_runs * marginal
    print(f"cornell {RES[0]}x{RES[1]}, {SPP} spp, path tracer; {args.runs} runs; best of {args.repeat}")
    print(f"  lterror generate (incl. worker start-up): {lt:8.2f} runs/s  (all: {', '.join(f'{x:.1f}' for x in lts)})")
    print(f"  bare mi.render loop, one process:         {bare:8.2f} runs/s"
          f"  (+ {startup:.2f} s once for import and scene load; all: {', '.join(f'{x:.1f}' for x in bares)})")
    bare_total = bare / (1 + bare * startup / args.runs)
    print(f"    same with its start-up counted:         {bare_total:8.2f} runs/s")
    print(f"  one mitsuba process per run:              {per_proc:8.2f} runs/s")
    print(f"  overhead vs bare (start-up counted):      {100 * (1 - lt / bare_total):+.1f} %  (goal <= 3 %)")
    print(f"  speed-up vs one process per run:          {lt / per_proc:.2f}x  (goal >= 2x)")
    print(f"  marginal time per run ({args.small_runs} and {args.runs} runs): {1e3 * marginal:.1f} ms, "
          f"{marginal * bare:.3f}x the bare loop's {1e3 / bare:.1f} ms (goal <= 1.05x); start-up "
          f"{intercept:.2f} s (goal <= 3 s)")


if __name__ == "__main__":
    main()
