"""Cycles PT against Mitsuba 3 ``path`` at equal ``max_depth``: the statistic of
tests/render/test_cycles.py::test_agrees_with_mitsuba_at_equal_depth, printed for any scene and
depths (run it in ``.venv-cycles``, which has both renderers).

Per depth: the ratio of the Cycles mean to the Mitsuba mean for the whole image and its 2 x 2
blocks (luminance of the channel mean), z = difference / standard error (both renderers' runs),
and the test's tolerance (4.5 standard errors) over the mean. docs/cycles.md has the table. Usage::

    .venv-cycles/bin/python benchmarks/cycles_agreement.py cornell --depths 2 3 8 [--runs 8]
        [--cycles-spp 128] [--mitsuba-spp 512] [--size 24]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def block_stats(images, k=2):
    """Per-run luminance of the whole image and of k x k blocks -> (mean, standard error)."""
    y = np.array([im.mean(axis=2) for im in images], dtype=np.float64)
    n, h, w = y.shape
    b = y[:, : h // k * k, : w // k * k].reshape(n, k, h // k, k, w // k).mean(axis=(2, 4)).reshape(n, -1)
    v = np.concatenate([y.mean(axis=(1, 2))[:, None], b], axis=1)
    return v.mean(axis=0), v.std(axis=0, ddof=1) / np.sqrt(n)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene")
    ap.add_argument("--depths", type=int, nargs="+", required=True)
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--cycles-spp", type=int, default=128)
    ap.add_argument("--mitsuba-spp", type=int, default=512)
    ap.add_argument("--size", type=int, default=24)
    args = ap.parse_args(argv)
    from lterror.render.cycles import CyclesBackend
    from lterror.render.mitsuba import MitsubaBackend
    from lterror.scenes import builtin_scene

    res = (args.size, args.size)
    for depth in args.depths:
        t0 = time.perf_counter()
        c = CyclesBackend()
        c.prepare(builtin_scene(args.scene), {"max_depth": depth}, resolution=res, threads=2)
        c.warmup()
        cm, cs = block_stats([c.render(seed=s, spp=args.cycles_spp).image for s in range(args.runs)])
        c.close()
        t1 = time.perf_counter()
        m = MitsubaBackend()
        m.prepare(builtin_scene(args.scene), {"max_depth": depth}, resolution=res, threads=2)
        mm, ms = block_stats([m.render(seed=1000 + s, spp=args.mitsuba_spp).image for s in range(args.runs)])
        t2 = time.perf_counter()
        se = np.sqrt(cs**2 + ms**2)
        print(f"{args.scene} depth {depth}: ratio {(cm / mm).round(4)} z {((cm - mm) / se).round(2)} "
              f"tolerance/mean {4.5 * se[0] / mm[0]:.4f} (cycles {t1 - t0:.1f} s, mitsuba {t2 - t1:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
