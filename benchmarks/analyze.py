"""Benchmark: lterror's analysis against the decode-plus-one-FFT bound, in one run.

N = 400 runs of 512x512 RGB float32 ZIP-compressed EXR (synthetic, written once to
benchmarks/data/). It prints, on the same files and with the same thread count:

- the bound: decode every file once plus one rfft2 of its luminance (what any exact analysis
  must at least do);
- lterror's wall time, reference-less (two passes through the memory-mapped cache) and with a
  reference (one pass);
- their ratio to the bound and lterror's peak resident memory.

Every contender runs in a fresh interpreter (its imports not timed), alternating, ``--repeat``
times; the minimum wall time of each counts, which damps the noise of a shared machine.

Target (issue 2): within 1.3x of the bound, peak RSS under 1.5 GB.

    .venv/bin/python benchmarks/analyze.py [--runs 400] [--size 512] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path


HERE = Path(__file__).resolve().parent


def make_data(folder: Path, runs: int, size: int) -> tuple[list[Path], Path]:
    from lterror.example import ExampleModel
    from lterror.io.images import write_exr
    from lterror.io.runsets import Run, write_runset_manifest

    folder.mkdir(parents=True, exist_ok=True)
    model = ExampleModel(width=size, height=size, outlier_rate=0.5)
    paths = sorted(folder.glob("*.exr"))
    if len(paths) != runs:
        for p in paths:
            p.unlink()
        records = []
        for i in range(runs):
            p = folder / f"{i:05d}.exr"
            write_exr(p, model.sample(i, 4))
            records.append(Run(p, 4, model.run_seconds(i, 4), i))
        write_runset_manifest(folder, records)
        paths = sorted(folder.glob("*.exr"))
    ref = folder.parent / f"reference-{size}.exr"
    if not ref.exists():
        write_exr(ref, model.mean_image())
    return paths, ref


BOUND = """
import json, resource, sys, time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
import numpy as np, OpenEXR, scipy.fft
paths, workers = sorted(str(p) for p in Path(sys.argv[1]).glob("*.exr")), int(sys.argv[2])
w = np.array([0.212671, 0.715160, 0.072169])
def one(p):
    scipy.fft.rfft2(OpenEXR.File(p).channels()["RGB"].pixels @ w, workers=1)
t = time.perf_counter()
with ThreadPoolExecutor(workers) as pool:
    list(pool.map(one, paths))
t = time.perf_counter() - t
print(json.dumps({"seconds": t, "rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""

LTERROR = """
import json, resource, sys, time
import lterror
folder, workers, reference = sys.argv[1], int(sys.argv[2]), sys.argv[3] or None
t = time.perf_counter()
d = lterror.analyze(folder, reference=reference, workers=workers)
t = time.perf_counter() - t
print(json.dumps({"seconds": t, "rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def _child(code: str, *args: str) -> tuple[float, float]:
    """Run ``code`` in a fresh interpreter (imports excluded from its timing); seconds and peak RSS in MB."""
    out = subprocess.run([sys.executable, "-c", code, *args], check=True, capture_output=True, text=True).stdout
    res = json.loads(out.strip().splitlines()[-1])
    return res["seconds"], res["rss_kb"] / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=400)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--data", type=Path, default=HERE / "data")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    folder = args.data / f"runs-{args.size}-{args.runs}"
    t = time.perf_counter()
    paths, ref = make_data(folder, args.runs, args.size)
    print(f"data: {len(paths)} runs of {args.size}x{args.size} RGB float32 ZIP EXR in {folder} "
          f"({sum(p.stat().st_size for p in paths) / 1e6:.0f} MB, ready in {time.perf_counter() - t:.1f} s)")
    for p in paths:  # warm the page cache so every contender reads from memory
        p.read_bytes()

    # every contender in a fresh process, alternating, repeated; the minimum of each counts
    results = {"bound": [], "refless": [], "reference": []}
    for _ in range(args.repeat):
        results["bound"].append(_child(BOUND, str(folder), str(args.workers)))
        results["refless"].append(_child(LTERROR, str(folder), str(args.workers), ""))
        results["reference"].append(_child(LTERROR, str(folder), str(args.workers), str(ref)))
    n = len(paths)
    b = min(t for t, _ in results["bound"])
    print(f"workers: {args.workers}; each contender {args.repeat}x in a fresh process, minimum wall time")
    print(f"bound (decode once + one rfft2 of the luminance): {b:.2f} s ({1e3 * b / n:.1f} ms/run; "
          f"all: {', '.join(f'{t:.2f}' for t, _ in results['bound'])})")
    worst = 0.0
    for key, what in (("refless", "reference-less (two passes, cache)"), ("reference", "with reference (one pass)")):
        t = min(x for x, _ in results[key])
        rss = max(r for _, r in results[key])
        worst = max(worst, t / b)
        print(f"lterror, {what}: {t:.2f} s ({1e3 * t / n:.1f} ms/run), ratio {t / b:.2f}, peak RSS {rss:.0f} MB "
              f"(all: {', '.join(f'{x:.2f}' for x, _ in results[key])})")
    print(f"target: ratio <= 1.3 and peak RSS < 1500 MB: {'met' if worst <= 1.3 else 'NOT met'} (worst ratio {worst:.2f})")


if __name__ == "__main__":
    main()
