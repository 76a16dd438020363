"""Benchmark: the whole `lterror analyze` command against the decode-plus-one-FFT bound (issue 13).

On N runs of S x S RGB float32 ZIP-compressed EXR (synthetic, from lterror.example, written once
under --data), with the same files and thread count, each contender a fresh process timed from
the outside, imports included:

- the bound: a Python process that imports numpy, OpenEXR and scipy.fft, decodes every file once
  and takes one rfft2 of its luminance on ``--workers`` threads (what any exact analysis must at
  least do; BLAS on one thread, so that OpenBLAS's idle threads do not slow it down);
- ``lterror analyze RUNS --reference REF --workers W --out TMP`` (one pass) and the same without
  ``--reference`` (two passes through the reference-less cache), as a user runs them;
- where the reference-less cache lives in memory, the cache's fresh memory alone: a Python process
  that opens the same :class:`lterror.analysis.cache.MemoryCache` (N slots of the region's float64
  luminance) and makes every slot resident on ``--workers`` threads, as pass 1 does (huge or 4 KB
  pages, whichever is faster to touch), and nothing else. Its own time for that (imports left
  out) added to the bound's is what an exact reference-less analysis costs at least with its runs
  held in memory: on a virtual machine whose host takes freed memory back (free page reporting),
  fresh memory costs from 0.04 to 3 ms per MB, and at 4000 x 256 x 256 that is 0.1 s to 6 s of CPU
  that neither lterror's code nor the bound's pays otherwise.

The contenders alternate ``--repeat`` times; each one's minimum wall time counts (the machine is
shared), and the CPU time (user + system) of the same runs is printed beside it, with the median
and range of the paired ratios (each repeat against the bound's run of the same repeat), which
one fast run of either side does not decide. Peak RSS comes
from the kernel's rusage of each process; reference-less, the cache is subtracted where it lives
in memory (its size and place are printed).

    python benchmarks/analyze.py [--runs 400] [--size 512] [--workers 2] [--repeat 3] [--numpy]
    python benchmarks/analyze.py --memory 100,400,1600        # peak RSS against N
    python benchmarks/analyze.py --runs 4000 --size 256 --data /tmp/lterror-bench --remove-data
    python benchmarks/analyze.py --report --runs 400 --size 128        # lterror report, 4 x 400 runs,
                                                                       # against --workers 1

Targets (issue 13): with a reference <= 1.15 x the bound, reference-less <= 1.3 x; peak RSS
without the cache < 1.5 GB and flat in N; the report of 4 algorithms x 400 runs at 128^2 < 10 s.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SPP = 4

BOUND = """
import sys
from concurrent.futures import ThreadPoolExecutor
import numpy as np, OpenEXR, scipy.fft
paths = [line for line in open(sys.argv[1]).read().splitlines() if line]
workers = int(sys.argv[2])
w = np.array([0.212671, 0.715160, 0.072169])
def chunk(part):
    for p in part:
        scipy.fft.rfft2(OpenEXR.File(p).channels()["RGB"].pixels @ w, workers=1)
with ThreadPoolExecutor(workers) as pool:
    list(pool.map(chunk, [paths[k::workers] for k in range(workers)]))
"""

#: the cache's fresh memory alone: argv = n, size, workers, file for the seconds spent touching
FRESH = """
import sys, time
from concurrent.futures import ThreadPoolExecutor
from lterror.analysis.cache import MemoryCache
n, size, workers = (int(a) for a in sys.argv[1:4])
cache = MemoryCache(n, (1, size, size))
def chunk(part):
    for i in part:
        cache.slot(i)[0, 0, 0] = 1.0
t = time.perf_counter()
with ThreadPoolExecutor(workers) as pool:
    list(pool.map(chunk, [range(k, n, workers) for k in range(workers)]))
elapsed = time.perf_counter() - t
huge = cache.huge_pages
cache.close()
open(sys.argv[4], "w").write(f"{elapsed} {int(huge)}")
"""


def make_data(root: Path, runs: int, size: int) -> tuple[Path, Path]:
    """``root/all-SIZE`` with at least ``runs`` runs (grown as needed) and the true mean image."""
    from lterror.example import ExampleModel
    from lterror.io.images import write_exr

    folder = root / f"all-{size}"
    folder.mkdir(parents=True, exist_ok=True)
    model = ExampleModel(width=size, height=size, outlier_rate=0.5)
    for i in range(runs):
        p = folder / f"{i:05d}.exr"
        if not p.exists():
            write_exr(p, model.sample(i, SPP))
    ref = root / f"reference-{size}.exr"
    if not ref.exists():
        write_exr(ref, model.mean_image())
    return folder, ref


def remove_data(root: Path, size: int, sizes: list[int]) -> None:
    """Delete what :func:`make_data` and :func:`subset` wrote under ``root`` for ``size`` (the
    runs, their hard-linked subsets and the reference), and ``root`` itself if that left it
    empty; nothing else in ``root`` is touched."""
    for folder in [root / f"runs-{size}-{n}" for n in sizes] + [root / f"all-{size}"]:
        if folder.is_dir():
            for p in folder.iterdir():
                if p.is_file() and (p.suffix == ".exr" or p.name == "manifest.csv"):
                    p.unlink()
            with contextlib.suppress(OSError):
                folder.rmdir()  # only if nothing else is left in it
    with contextlib.suppress(OSError):
        (root / f"reference-{size}.exr").unlink()
        root.rmdir()


def subset(root: Path, size: int, runs: int) -> Path:
    """``root/runs-SIZE-N``: hard links to the first N runs of ``all-SIZE`` and their manifest."""
    from lterror.example import ExampleModel
    from lterror.io.runsets import Run, write_runset_manifest

    source, folder = root / f"all-{size}", root / f"runs-{size}-{runs}"
    folder.mkdir(exist_ok=True)
    model = ExampleModel(width=size, height=size, outlier_rate=0.5)
    records = []
    for i in range(runs):
        p = folder / f"{i:05d}.exr"
        if not p.exists():
            os.link(source / p.name, p)
        records.append(Run(p, SPP, model.run_seconds(i, SPP), i))
    if not (folder / "manifest.csv").exists():
        write_runset_manifest(folder, records)
    return folder


def run(cmd: list[str], env: dict | None = None) -> dict:
    """Wall time, CPU time and peak RSS (MB) of one process, from outside: the rusage of exactly
    this child (os.wait4 on its pid)."""
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    err = proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t
    if proc.returncode:
        raise SystemExit(f"{' '.join(cmd[:3])} ... exited {proc.returncode}:\n{err.decode(errors='replace')[-2000:]}")
    return {"wall": wall, "cpu": usage.ru_utime + usage.ru_stime, "rss": usage.ru_maxrss / 1024}


def contenders(folder: Path, ref: Path, workers: int, out: Path, *, fresh: tuple[int, int] | None = None
               ) -> dict[str, list[str]]:
    """The commands, in the order they alternate. ``fresh`` = (N, region side): also the cache's
    fresh memory alone, right after the bound, so that it meets the host as the reference-less
    run does (the reference's run between them gives the host time to take the memory back)."""
    lterror = str(Path(sys.executable).with_name("lterror"))
    paths = sorted(str(p) for p in folder.glob("*.exr"))
    listing = out / "paths.txt"
    listing.write_text("\n".join(paths) + "\n")
    common = ["analyze", str(folder), "--workers", str(workers), "--name", "bench", "--out", str(out)]
    cmds = {"bound": [sys.executable, "-c", BOUND, str(listing), str(workers)]}
    if fresh is not None:
        cmds["fresh"] = [sys.executable, "-c", FRESH, str(fresh[0]), str(fresh[1]), str(workers),
                         str(out / "fresh.txt")]
    cmds["reference"] = [lterror, *common, "--reference", str(ref)]
    cmds["refless"] = [lterror, *common]
    return cmds


def cache_facts(n: int, size: int) -> tuple[int, str]:
    """The reference-less cache's size and place, by the rule lterror uses (lterror.analysis.cache)."""
    from lterror.analysis.cache import planned_place

    nbytes = 8 * size * size * n
    return nbytes, planned_place(nbytes)


def _walls(results: list[dict]) -> str:
    return ", ".join(f"{r['wall']:.2f}" for r in results)


def _paired(results: list[dict], bound: list[dict]) -> str:
    """Each repeat's wall time over the bound's run of the same repeat (run just before it): a
    steadier figure than the ratio of minima, which one fast run of either side decides."""
    ratios = sorted(r["wall"] / b["wall"] for r, b in zip(results, bound))
    return f"paired {statistics.median(ratios):.2f} median, {ratios[0]:.2f}-{ratios[-1]:.2f}"


def compare(folder: Path, ref: Path, args, n: int) -> None:
    from lterror import native

    env_bound = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    env_numpy = dict(os.environ, LTERROR_NO_KERNEL="1")
    nbytes, place = cache_facts(n, args.size)
    in_memory = place.startswith("in memory")
    with tempfile.TemporaryDirectory(prefix="lterror-bench-out-") as tmp:
        cmds = contenders(folder, ref, args.workers, Path(tmp), fresh=(n, args.size) if in_memory else None)
        if args.numpy:  # the same commands on the numpy passes, for the kernel's share
            cmds["reference-numpy"] = cmds["reference"]
            cmds["refless-numpy"] = cmds["refless"]
        envs = {"bound": env_bound, "reference-numpy": env_numpy, "refless-numpy": env_numpy}
        results: dict[str, list[dict]] = {k: [] for k in cmds}
        for _ in range(args.repeat):
            for key, cmd in cmds.items():
                results[key].append(run(cmd, envs.get(key)))
                if key == "fresh":
                    touch, huge = (Path(tmp) / "fresh.txt").read_text().split()
                    results[key][-1].update(touch=float(touch), huge=huge == "1", workers=args.workers)
    best = {k: min(v, key=lambda r: r["wall"]) for k, v in results.items()}
    cpu = {k: min(r["cpu"] for r in v) for k, v in results.items()}
    b = best["bound"]
    print(f"workers {args.workers}; {args.repeat} alternating repeats, each contender a fresh process timed "
          f"from outside (imports included); minimum wall time, minimum CPU time (user + system); "
          f"lterror runs its {native.describe()}")
    print(f"  bound (decode + rfft2 of the luminance): {b['wall']:6.2f} s  ({1e3 * b['wall'] / n:.2f} ms/run)"
          f"  cpu {cpu['bound']:6.2f} s  peak RSS {b['rss']:.0f} MB"
          f"  (all: {_walls(results['bound'])})")
    verdicts = []
    for key, what, goal in (("reference", "lterror with a reference", 1.15), ("refless", "lterror reference-less", 1.3)):
        r = best[key]
        ratio, cpu_ratio = r["wall"] / b["wall"], cpu[key] / cpu["bound"]
        rss = max(x["rss"] for x in results[key])
        line = (f"  {what + ':':39s} {r['wall']:6.2f} s  ratio {ratio:.2f} (goal <= {goal})  cpu {cpu[key]:6.2f} s "
                f"(ratio {cpu_ratio:.2f})  peak RSS {rss:.0f} MB")
        if key == "refless":
            line += (f", {rss - nbytes / 2**20 * in_memory:.0f} MB without the cache "
                     f"(cache {nbytes / 1e9:.2f} GB, {place})")
        print(line + f"  (all: {_walls(results[key])}; {_paired(results[key], results['bound'])})")
        verdicts.append(ratio <= goal)
    if "fresh" in results:
        print(_fresh_lines(results, nbytes))
    for key, what in (("reference-numpy", "with a reference, numpy passes"), ("refless-numpy", "reference-less, numpy passes")):
        if key in best:
            r = best[key]
            print(f"  {what + ':':39s} {r['wall']:6.2f} s  ratio {r['wall'] / b['wall']:.2f}  cpu {cpu[key]:6.2f} s "
                  f"(ratio {cpu[key] / cpu['bound']:.2f})  (all: {_walls(results[key])})")
    print(f"  targets met: {'yes' if all(verdicts) else 'NO'}")


def _fresh_lines(results: dict[str, list[dict]], nbytes: int) -> str:
    """The cache's fresh memory alone, and the reference-less run against the bound plus it (each
    repeat against the bound's and the fresh memory's runs of the same repeat)."""
    fresh = results["fresh"]
    touches = [r["touch"] for r in fresh]
    mb = nbytes / 2**20
    label, workers = "the cache's fresh memory alone:", results["fresh"][0].get("workers", 2)
    lines = [f"  {label:39s} {min(touches):6.2f} s to make {nbytes / 1e9:.2f} GB resident "
             f"({1e3 * min(touches) / mb:.2f}-{1e3 * max(touches) / mb:.2f} ms of wall time per MB on {workers} "
             f"threads; {'huge pages in some' if any(r['huge'] for r in fresh) else '4 KB pages'}; "
             f"all: {', '.join(f'{t:.2f}' for t in touches)})"]
    floors = [b["wall"] + f["touch"] for b, f in zip(results["bound"], fresh)]
    ratios = sorted(r["wall"] / f for r, f in zip(results["refless"], floors))
    best = min(r["wall"] for r in results["refless"]) / min(floors)
    lines.append(f"  {'reference-less against bound + that:':39s}        ratio {best:.2f} (minima), paired "
                 f"{statistics.median(ratios):.2f} median, {ratios[0]:.2f}-{ratios[-1]:.2f}  (bound + fresh memory: "
                 f"{', '.join(f'{f:.2f}' for f in floors)} s)")
    return "\n".join(lines)


def memory_series(root: Path, ref: Path, args, sizes: list[int]) -> None:
    print(f"peak RSS against N ({args.size}x{args.size}, workers {args.workers}, one run each):")
    for n in sizes:
        folder = subset(root, args.size, n)
        with tempfile.TemporaryDirectory(prefix="lterror-bench-out-") as tmp:
            cmds = contenders(folder, ref, args.workers, Path(tmp))
            with_ref = run(cmds["reference"])
            refless = run(cmds["refless"])
        nbytes, place = cache_facts(n, args.size)
        in_memory = place.startswith("in memory")
        print(f"  N = {n:5d}: with a reference {with_ref['rss']:6.0f} MB; reference-less {refless['rss']:6.0f} MB, "
              f"{refless['rss'] - nbytes / 2**20 * in_memory:5.0f} MB without the cache "
              f"(cache {nbytes / 1e9:.2f} GB, {place})")


#: the report benchmark's four synthetic "algorithms": (white, lowfreq, outliers) of ExampleModel
REPORT_MODELS = {"smooth": (0.5, 0.2, 0.0), "blotchy": (0.3, 0.4, 0.0), "fireflies": (0.5, 0.2, 3.0),
                 "noisy": (0.9, 0.1, 0.5)}


def report_benchmark(root: Path, runs: int, size: int, repeat: int) -> None:
    """``lterror report`` of a folder of 4 descriptors of ``runs`` runs each (made once)."""
    from lterror.example import ExampleModel, write_example

    lterror = str(Path(sys.executable).with_name("lterror"))
    base = root / f"report-{size}-{runs}"
    descriptors = base / "descriptors"
    t = time.perf_counter()
    for k, (name, (white, lowfreq, outliers)) in enumerate(REPORT_MODELS.items()):
        if not (descriptors / f"{name}.json").exists():
            model = ExampleModel(width=size, height=size, white=white, lowfreq=lowfreq, outlier_rate=outliers)
            folder = base / name
            if not (folder / "runs" / "manifest.csv").exists():
                write_example(folder, runs=runs, spp=SPP, seed=k + 1, model=model)
            run([lterror, "analyze", str(folder / "runs"), "--reference", str(folder / "reference.exr"),
                 "--name", name, "--out", str(descriptors)])
    print(f"report data: {len(REPORT_MODELS)} algorithms x {runs} runs of {size}x{size} under {base} "
          f"(ready in {time.perf_counter() - t:.0f} s)")
    # the default (figures saved on every core) against --workers 1 (all in the one process),
    # alternating; the CPU time is the command's own, its worker processes' included
    results: dict[str, list[dict]] = {"default": [], "one": []}
    with tempfile.TemporaryDirectory(prefix="lterror-bench-report-") as tmp:
        for i in range(repeat):
            for key in (("default", "one") if i % 2 == 0 else ("one", "default")):
                shutil.rmtree(Path(tmp) / "report", ignore_errors=True)
                extra = ["--workers", "1"] if key == "one" else []
                results[key].append(run([lterror, "report", str(descriptors), "--out", str(Path(tmp) / "report"),
                                         *extra]))
    for key, what in (("default", "lterror report:"), ("one", "lterror report --workers 1:")):
        best = min(results[key], key=lambda r: r["wall"])
        print(f"  {what:28s} {best['wall']:.2f} s{' (goal < 10 s)' if key == 'default' else ''}, "
              f"cpu {best['cpu']:.2f} s, peak RSS {best['rss']:.0f} MB  (all: {_walls(results[key])})")
    ratios = sorted(a["wall"] / b["wall"] for a, b in zip(results["default"], results["one"]))
    print(f"  on every core against one: {min(r['wall'] for r in results['default']) / min(r['wall'] for r in results['one']):.2f}"
          f" (minima), paired {statistics.median(ratios):.2f} median, {ratios[0]:.2f}-{ratios[-1]:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=400)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--data", type=Path, default=HERE / "data")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--memory", default=None, help="comma-separated N: peak RSS at each instead of the timing")
    ap.add_argument("--report", action="store_true",
                    help="time `lterror report` of 4 algorithms x --runs runs at --size instead")
    ap.add_argument("--numpy", action="store_true",
                    help="also time both analyses on the numpy passes (LTERROR_NO_KERNEL=1)")
    ap.add_argument("--remove-data", action="store_true",
                    help="delete the runs and reference it wrote under --data afterwards (the 4000-run set is 2.4 GB)")
    args = ap.parse_args()

    if args.report:
        report_benchmark(args.data, args.runs, args.size, args.repeat)
        return
    sizes = [int(s) for s in args.memory.split(",")] if args.memory else [args.runs]
    t = time.perf_counter()
    try:
        _, ref = make_data(args.data, max(sizes), args.size)
        folders = {n: subset(args.data, args.size, n) for n in sizes}
        mb = sum(p.stat().st_size for p in folders[max(sizes)].glob("*.exr")) / 1e6
        print(f"data: up to {max(sizes)} runs of {args.size}x{args.size} RGB float32 ZIP EXR under {args.data} "
              f"({mb:.0f} MB, ready in {time.perf_counter() - t:.0f} s); free disk: "
              f"{shutil.disk_usage(args.data).free / 1e9:.0f} GB")
        for p in folders[max(sizes)].glob("*.exr"):  # the page cache holds every file for every contender
            p.read_bytes()
        if args.memory:
            memory_series(args.data, ref, args, sizes)
        else:
            compare(folders[args.runs], ref, args, args.runs)
    finally:
        if args.remove_data:
            remove_data(args.data, args.size, sizes)


if __name__ == "__main__":
    main()
