"""Render preview pictures of the built-in scenes (the ones in ``docs/scenes.md``).

``python -m lterror.scenes.preview [--out docs/img] [--size 192] [--spp 256] [--only LABEL ...]``
renders every built-in scene (or only the previews named, e.g. ``--only bottle bathroom``) with Mitsuba 3 (``path``, box filter) and writes ``scene-<name>.png``: the linear
image times ``2**exposure`` (the per-scene exposure in :data:`EXPOSURE`, in stops), clipped, then
encoded with the sRGB transfer curve (the report's :func:`lterror.report.images.tonemap`). The PNGs are for looking at only; never analyse them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from lterror.io.atomic import atomic_path
from lterror.report._style import plt
from lterror.report.images import tonemap

#: exposure in stops per preview (``ajar`` is dark by design: its camera room is lit through the gap)
EXPOSURE = {"cornell": 0.0, "caustic": 0.0, "torus": 0.0, "ajar": 1.0, "box": 0.0, "bottle": 0.0,
            "bathroom": 0.0}
#: extra preview variants beside the defaults: (file suffix, scene, parameters)
VARIANTS = (("glossy", "torus", {"material": "glossy"}), ("light4", "box", {"light_size": 4.0}),
            ("light025", "box", {"light_size": 0.25, "glass_roughness": 1 / 2048}),
            ("empty", "bottle", {"liquid": False}))


def write_png(path: Path, image: np.ndarray, exposure: float) -> None:
    with atomic_path(path) as tmp:
        plt.imsave(tmp, tonemap(image, exposure=exposure)[0], format="png")


def main(argv: list[str] | None = None) -> int:
    from lterror.render.mitsuba import MitsubaBackend
    from lterror.scenes import BUILTIN_SCENES, builtin_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs/img"))
    ap.add_argument("--size", type=int, default=192)
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--only", nargs="+", metavar="LABEL", help="previews to render (scene names, or "
                    "variants such as torus-glossy); default: all")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    jobs = [(name, name, {}) for name in BUILTIN_SCENES]
    jobs += [(f"{scene}-{suffix}", scene, params) for suffix, scene, params in VARIANTS]
    if args.only:
        unknown = sorted(set(args.only) - {label for label, _, _ in jobs})
        if unknown:
            ap.error(f"--only: unknown preview(s) {', '.join(unknown)}; allowed: "
                     f"{', '.join(label for label, _, _ in jobs)}")
        jobs = [job for job in jobs if job[0] in args.only]
    for label, scene, params in jobs:
        spp = args.spp * (4 if scene == "ajar" else 1)  # path tracing struggles with the gap
        b = MitsubaBackend()
        b.prepare(builtin_scene(scene, **params), {"integrator": "path"},
                  resolution=(args.size, args.size), threads=args.threads)
        r = b.render(seed=1, spp=spp)
        path = args.out / f"scene-{label}.png"
        write_png(path, r.image, EXPOSURE[scene])
        print(f"{path}: {scene} {params or ''} {args.size}x{args.size}, {r.spp} spp, "
              f"exposure {EXPOSURE[scene]:+g}, {r.seconds:.1f} s ({r.extra['variant']})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
