"""Benchmark: lterror's analysis against the decode-plus-one-FFT bound, in one run.

N = 400 runs of 512x512 RGB float32 ZIP-compressed EXR (synthetic, written once to
benchmarks/data/). It prints, on the same files and with the same thread count:

- the bound: decode every file once plus one rfft2 of its luminance (what any exact analysis
  must at least do);
- lterror's wall time, reference-less (two passes through the memory-mapped cache) and with a
  reference (one pass), each in a fresh process;
- their ratio to the bound and lterror's peak resident memory.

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
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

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


def bound(paths: list[Path], workers: int) -> float:
    import OpenEXR
    import scipy.fft

    w = np.array([0.212671, 0.715160, 0.072169])

    def one(p):
        img = OpenEXR.File(str(p)).channels()["RGB"].pixels
        scipy.fft.rfft2(img @ w, workers=1)

    t = time.perf_counter()
    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(one, paths))
    return time.perf_counter() - t


def lterror_in_subprocess(folder: Path, workers: int, reference: Path | None) -> tuple[float, float]:
    code = (
        "import json, resource, sys, time, lterror\n"
        "t = time.perf_counter()\n"
        f"d = lterror.analyze({str(folder)!r}, reference={None if reference is None else str(reference)!r}, workers={workers})\n"
        "t = time.perf_counter() - t\n"
        "print(json.dumps({'seconds': t, 'rss_kb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, 'n': d.n}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    res = json.loads(out.strip().splitlines()[-1])
    return res["seconds"], res["rss_kb"] / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=400)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--data", type=Path, default=HERE / "data")
    args = ap.parse_args()

    folder = args.data / f"runs-{args.size}-{args.runs}"
    t = time.perf_counter()
    paths, ref = make_data(folder, args.runs, args.size)
    print(f"data: {len(paths)} runs of {args.size}x{args.size} RGB float32 ZIP EXR in {folder} "
          f"({sum(p.stat().st_size for p in paths) / 1e6:.0f} MB, ready in {time.perf_counter() - t:.1f} s)")
    for p in paths:  # warm the page cache so every contender reads from memory
        p.read_bytes()

    b1 = bound(paths, args.workers)
    refless, rss_refless = lterror_in_subprocess(folder, args.workers, None)
    withref, rss_withref = lterror_in_subprocess(folder, args.workers, ref)
    b2 = bound(paths, args.workers)
    b = min(b1, b2)
    n = len(paths)
    print(f"workers: {args.workers}")
    print(f"bound (decode once + one rfft2 of the luminance): {b:.2f} s ({1e3 * b / n:.1f} ms/run; "
          f"two measurements {b1:.2f} s, {b2:.2f} s)")
    print(f"lterror, reference-less (two passes, cache): {refless:.2f} s ({1e3 * refless / n:.1f} ms/run), "
          f"ratio {refless / b:.2f}, peak RSS {rss_refless:.0f} MB")
    print(f"lterror, with reference (one pass):         {withref:.2f} s ({1e3 * withref / n:.1f} ms/run), "
          f"ratio {withref / b:.2f}, peak RSS {rss_withref:.0f} MB")
    print(f"target: ratio <= 1.3, peak RSS < 1500 MB: "
          f"{'met' if max(refless, withref) / b <= 1.3 and max(rss_refless, rss_withref) < 1500 else 'NOT met'}")


if __name__ == "__main__":
    main()
