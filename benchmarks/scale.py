"""Dask against the local executor and the local analysis, in one run (numbers in docs/cluster.md).

Generation
    Built-in ``cornell`` at 128x128, Mitsuba ``path``, one thread per run, ``--spp`` samples
    (64: about 0.5 CPU seconds a run here). Configurations: the local executor at 1 and 2 workers,
    ``--dask local:1`` and ``local:2`` (a LocalCluster started once per configuration, outside the
    timings). The time per run is the *marginal* one, ``(T(N2) - T(N1)) / (N2 - N1)`` from two
    study sizes, so what every ``generate`` pays once (worker start, scene load, JIT) cancels;
    configurations and sizes alternate, ``--repeats`` times, and the minimum is kept (the machine
    is shared). Goals: Dask's time per run at most 5 % above the local executor's at the same
    number of workers, and ``local:2`` at least 1.8x the throughput of ``local:1``.

Analysis
    ``--runs`` synthetic runs (lterror.example) at ``--size`` squared; the local analysis (2
    threads) against ``analyze(client=)`` on ``local:2``, with the exact reference, and without
    (both ways of pass 2: keeping each chunk on its worker, and decoding twice), with the time of
    each pass. Goal with a reference: at most 1.2x the local time.

Child process
    What a render in a child process costs per run (how a Dask worker can stop a hung render):
    tiny renders in this process against the same through a render host.

Usage: ``python benchmarks/scale.py [--spp 64] [--runs 400] [--size 512] [--repeats 2] [--skip-generate]
[--skip-analysis] [--data DIR]`` (``--data`` keeps the synthetic runs between invocations).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import tempfile
import time
from pathlib import Path

STUDY = """
name = "scale"
seed = 1
runs = {runs}
threads = 1
resolution = [128, 128]
[[scene]]
name = "cornell"
[[algorithm]]
name = "pt"
renderer = "mitsuba"
integrator = "path"
spp = {spp}
"""


@contextlib.contextmanager
def cluster(k: int):
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=k, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0") as c, \
            Client(c) as client:
        yield client


def _cpu_seconds() -> float:
    """This process's CPU seconds, with those of its children that have ended (the local workers,
    a Dask worker's render processes)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def cpu_seconds(client=None) -> float:
    """CPU seconds of this process (with the in-process scheduler) and of every Dask worker: a
    measure of the work done that the machine's other load does not change much."""
    return _cpu_seconds() + (sum(client.run(_cpu_seconds).values()) if client is not None else 0.0)


def generate_seconds(root: Path, runs: int, spp: int, *, workers: int, client=None) -> tuple[float, float]:
    """Wall and CPU seconds of one generate."""
    from lterror.runner import generate

    toml = root / f"study-{runs}.toml"
    toml.write_text(STUDY.format(runs=runs, spp=spp))
    out = Path(tempfile.mkdtemp(dir=root))
    c0, t0 = cpu_seconds(client), time.perf_counter()
    summary = generate(toml, out=out, workers=workers, client=client, progress=False)
    wall, cpu = time.perf_counter() - t0, cpu_seconds(client) - c0
    assert summary.ok and summary.rendered == runs, summary.format()
    return wall, cpu


def bench_generate(args) -> None:
    sizes = (args.small, args.large)
    best: dict[tuple[str, int], float] = {}
    cpu: dict[tuple[str, int], float] = {}
    with tempfile.TemporaryDirectory() as tmp, cluster(1) as c1, cluster(2) as c2:
        root = Path(tmp)
        configs = [c for c in [("local", 1, None), ("local", 2, None), ("dask", 1, c1), ("dask", 2, c2)]
                   if f"{c[0]}:{c[1]}" in args.configs]
        for rep in range(args.repeats):
            for name, k, client in configs:
                t = {n: generate_seconds(root, n, args.spp, workers=k, client=client) for n in sizes}
                per_run = (t[sizes[1]][0] - t[sizes[0]][0]) / (sizes[1] - sizes[0])
                cpu_run = (t[sizes[1]][1] - t[sizes[0]][1]) / (sizes[1] - sizes[0])
                best[(name, k)] = min(best.get((name, k), float("inf")), per_run)
                cpu[(name, k)] = min(cpu.get((name, k), float("inf")), cpu_run)
                print(f"  repeat {rep}: {name}:{k}: T({sizes[0]}) = {t[sizes[0]][0]:.2f} s, T({sizes[1]}) = "
                      f"{t[sizes[1]][0]:.2f} s -> {per_run:.3f} s per run; CPU {cpu_run:.3f} s per run", flush=True)
    print("generation (cornell 128x128, Mitsuba path, %d spp, 1 thread per run): marginal seconds per run" % args.spp)
    for (name, k), s in best.items():
        print(f"  {name}:{k}  {s:.3f} s per run  ({1 / s:.2f} runs/s); CPU {cpu[(name, k)]:.3f} s per run")
    for k in (1, 2):
        if ("local", k) not in best or ("dask", k) not in best:
            continue
        print(f"  Dask over local at {k} worker(s): {best[('dask', k)] / best[('local', k)] - 1:+.1%} per run (goal <= +5 %)")
    for k in (1, 2):
        if ("local", k) not in cpu or ("dask", k) not in cpu:
            continue
        extra = cpu[("dask", k)] - cpu[("local", k)]
        print(f"  Dask's extra CPU per run at {k} worker(s): {extra * 1e3:+.1f} ms = "
              f"{extra / cpu[('local', k)]:+.1%} of the local CPU per run")
    if ("dask", 1) in best and ("dask", 2) in best:
        print(f"  Dask local:2 / local:1 throughput: {best[('dask', 1)] / best[('dask', 2)]:.2f}x (goal >= 1.8x)")
    if ("local", 1) in best and ("local", 2) in best:
        print(f"  local executor 2 / 1 workers: {best[('local', 1)] / best[('local', 2)]:.2f}x")


class _Timer:
    """Seconds spent in named calls (wraps methods for the benchmark's breakdown)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}

    def wrap(self, owner, attr: str, label: str):
        original = getattr(owner, attr)

        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return original(*a, **k)
            finally:
                self.seconds[label] = self.seconds.get(label, 0.0) + time.perf_counter() - t0

        setattr(owner, attr, timed)
        return original


def bench_analysis(args) -> None:
    from lterror.analysis import analyze
    from lterror.analysis import dask as dask_analysis
    from lterror.analysis import kernel
    from lterror.example import ExampleModel, write_example

    data = Path(args.data) if args.data else Path(tempfile.mkdtemp())
    runs = data / "runs"
    if not (runs / "manifest.csv").is_file() or len(list(runs.glob("*.exr"))) != args.runs:
        t0 = time.perf_counter()
        write_example(data, runs=args.runs, spp=4, seed=1, model=ExampleModel(width=args.size, height=args.size))
        print(f"wrote {args.runs} synthetic runs of {args.size}x{args.size} in {time.perf_counter() - t0:.0f} s")
    reference = data / "reference.exr"
    timer = _Timer()
    timer.wrap(kernel.ThreadDriver, "map", "local passes (ThreadDriver.map)")
    timer.wrap(dask_analysis.DaskPasses, "decode", "dask pass 1 (decode)")
    timer.wrap(dask_analysis.DaskPasses, "errors", "dask pass 2 (errors)")
    timer.wrap(dask_analysis.DaskPasses, "planes", "dask shown runs' planes")
    timer.wrap(dask_analysis.DaskPasses, "__init__", "dask plan scattered")

    cases = [("reference, local (2 threads)", dict(reference=reference, workers=2), False),
             ("reference, dask local:2", dict(reference=reference), True),
             ("reference-less, local (2 threads)", dict(workers=2), False),
             ("reference-less, dask local:2, chunks kept on workers", dict(keep_on_workers=True), True),
             ("reference-less, dask local:2, decoded twice", dict(keep_on_workers=False), True)]
    best: dict[str, float] = {}
    cpu: dict[str, float] = {}
    parts: dict[str, dict[str, float]] = {}
    with cluster(2) as client:
        # a running cluster's workers have imported lterror once: not a cost of each analysis
        client.run(lambda: __import__("lterror.analysis.dask"))
        for rep in range(args.repeats):
            for label, opts, on_dask in cases:
                timer.seconds = {}
                c0, t0 = cpu_seconds(client), time.perf_counter()
                analyze(runs, **opts, **({"client": client} if on_dask else {}))
                wall, used = time.perf_counter() - t0, cpu_seconds(client) - c0
                print(f"  repeat {rep}: {label}: {wall:.2f} s, CPU {used:.2f} s", flush=True)
                cpu[label] = min(cpu.get(label, float("inf")), used)
                if wall < best.get(label, float("inf")):
                    best[label], parts[label] = wall, dict(timer.seconds)
    print(f"analysis of {args.runs} runs at {args.size}x{args.size} (minimum of {args.repeats}):")
    for label, _, _ in cases:
        breakdown = ", ".join(f"{k} {v:.2f} s" for k, v in parts[label].items())
        print(f"  {label}: {best[label]:.2f} s, CPU {cpu[label]:.2f} s ({breakdown})")
    ref_ratio = best["reference, dask local:2"] / best["reference, local (2 threads)"]
    print(f"  with a reference: Dask / local = {ref_ratio:.2f} (goal <= 1.2); CPU Dask / local = "
          f"{cpu['reference, dask local:2'] / cpu['reference, local (2 threads)']:.2f}")
    for label in ("reference-less, dask local:2, chunks kept on workers", "reference-less, dask local:2, decoded twice"):
        print(f"  {label}: Dask / local = {best[label] / best['reference-less, local (2 threads)']:.2f}; CPU "
              f"{cpu[label] / cpu['reference-less, local (2 threads)']:.2f}")


def bench_child_cost(args) -> None:
    """What rendering in a child process costs per run (the Dask worker's render host, which lets
    a timeout kill a hung render): the same tiny renders (cornell 16x16, 1 spp, EXR written) in
    this process, and through a render host; the difference per run."""
    from lterror.executors.base import Job, Task
    from lterror.executors.dask import _RenderHost
    from lterror.io import write_exr
    from lterror.render import get_backend
    from lterror.study import parse_study

    study = parse_study(STUDY.format(runs=2, spp=1).replace("[128, 128]", "[16, 16]"))
    (scene, algorithm), = study.pairs()
    job = Job(key="tiny", renderer=algorithm.renderer, scene=scene, algorithm=algorithm.options,
              resolution=study.resolution_for(scene), threads=1)
    n = args.child_runs
    with tempfile.TemporaryDirectory() as tmp:
        backend = get_backend(job.renderer)()
        backend.prepare(scene.load(resolution=job.resolution), dict(job.algorithm), resolution=job.resolution,
                        threads=1)
        backend.warmup()
        host = _RenderHost()
        host.run(job, Task(job="tiny", seed=0, spp=1, out=None))  # load and warm up there too
        best_in, best_host = float("inf"), float("inf")
        for rep in range(args.repeats):
            t0 = time.perf_counter()
            for i in range(n):
                write_exr(f"{tmp}/in-{i}.exr", backend.render(seed=i, spp=1).image, compression="none")
            best_in = min(best_in, (time.perf_counter() - t0) / n)
            t0 = time.perf_counter()
            for i in range(n):
                assert host.run(job, Task(job="tiny", seed=i, spp=1, out=f"{tmp}/host-{i}.exr")).ok
            best_host = min(best_host, (time.perf_counter() - t0) / n)
        host.close()
        backend.close()
    print(f"render in a child process (cornell 16x16, 1 spp, {n} runs, minimum of {args.repeats}): "
          f"{best_in * 1e3:.2f} ms per run in this process, {best_host * 1e3:.2f} ms through the render host: "
          f"{(best_host - best_in) * 1e3:+.2f} ms per run")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--spp", type=int, default=64)
    p.add_argument("--small", type=int, default=4, help="runs of the smaller study (marginal time per run)")
    p.add_argument("--large", type=int, default=20, help="runs of the larger study")
    p.add_argument("--runs", type=int, default=400)
    p.add_argument("--size", type=int, default=512)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--configs", default="local:1,local:2,dask:1,dask:2",
                   help="generation configurations to time (comma-separated)")
    p.add_argument("--data", default=None, help="folder for the synthetic runs (kept)")
    p.add_argument("--skip-generate", action="store_true")
    p.add_argument("--skip-analysis", action="store_true")
    p.add_argument("--child-runs", type=int, default=200, help="tiny renders for the child process's cost")
    p.add_argument("--skip-child", action="store_true")
    args = p.parse_args()
    if not args.skip_child:
        bench_child_cost(args)
    if not args.skip_generate:
        bench_generate(args)
    if not args.skip_analysis:
        bench_analysis(args)


if __name__ == "__main__":
    main()
