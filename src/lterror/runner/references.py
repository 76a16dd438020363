"""The references lterror renders itself: ``[[scene]] reference = { algorithm, spp, runs }``.

A scene with ``reference = { algorithm = "pt", spp = 1024, runs = 8 }`` gets a reference whose
own noise is known: ``runs`` (M) independent runs of that ``[[algorithm]]`` (its renderer and
settings, ``spp`` as the budget) rendered by the same workers as their own jobs, stored as
``DIR/references/<scene>/<idx:05d>_seed<seed>.exr`` and recorded in the manifest's
``reference_runs`` table (not runs of any pair: the analysis does not count them), resumable,
checked, retried with the same seed and bounded by the algorithm's ``timeout`` (or the table's)
exactly like the runs. Run ``idx`` of the reference of the ``i``-th scene gets
``derive_seed(study_seed, P + i, idx)`` (:func:`reference_seed`) with ``P`` the number of
(scene, algorithm) pairs: a block of the seed layout after every pair's, so no reference seed is
a run's. Once all M are done (in the same ``generate``, or a later one that finds the files
below missing or stale), the reference is written atomically, accumulated in float64:
``DIR/references/<scene>.exr`` (the mean, RGB float32), ``<scene>.variance.npy`` (float64
``(H, W, C)``: the per-pixel variance of that mean, the unbiased sample variance of the M runs
over M), ``<scene>.variance-Y.npy`` (float64 ``(H, W)``: the same for the luminance, whose
variance the channels' alone do not give) and ``<scene>.json`` (what it is: algorithm, spp,
runs, seeds, seconds, renderer, and the file names; written last), and the scene's pairs get ``reference =
"references/<scene>.exr"`` in the manifest, which ``lterror analyze DIR`` then uses. On resume a
changed ``algorithm`` or ``spp`` of the table is refused; a larger ``runs`` extends it (the seeds
do not depend on M).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lterror.errors import StudyError
from lterror.manifest import Manifest, now_utc
from lterror.runner.checks import _exr_problem
from lterror.runner.seeds import reference_seed
from lterror.runner.summary import GenerateSummary
from lterror.study import Study, reference_files
from lterror.studydir import StudyDir


REFERENCES_FOLDER = StudyDir.REFERENCES
REFERENCE_FORMAT = "lterror-reference"
REFERENCE_FORMAT_VERSION = 1


@dataclass
class _Reference:
    """One rendered reference while ``generate`` works on it."""

    index: int
    scene: Any
    algorithm: Any
    spec: Any
    seeds: list[int]
    todo: list[tuple[int, int]] = field(default_factory=list)
    skipped: int = 0
    rendered: int = 0
    mean: str | None = None  # relative to DIR, once written (or found usable)
    written: bool = False

    @property
    def job(self) -> str:
        return f"reference{self.index}"

    def report(self) -> dict[str, Any]:
        return {"scene": self.scene.name, "algorithm": self.algorithm.name, "spp": self.spec.spp,
                "runs": self.spec.runs, "done": self.skipped + self.rendered, "rendered": self.rendered,
                "skipped": self.skipped, "mean": self.mean, "written": self.written}


def _rendered_references(study: Study) -> list[_Reference]:
    n_pairs = len(study.pairs())  # the seed blocks of the pairs (a ladder's rungs share their pair's)
    return [_Reference(index=i, scene=s, algorithm=study.algorithm(s.rendered_reference.algorithm),
                       spec=s.rendered_reference,
                       seeds=[reference_seed(study.seed, n_pairs, i, idx) for idx in range(s.rendered_reference.runs)])
            for i, s in enumerate(study.scenes) if s.rendered_reference is not None]


def _reference_relpath(scene) -> str:
    return f"{REFERENCES_FOLDER}/{reference_files(scene.slug)['mean']}"


def _reference_usable(out: Path, r: _Reference, resolution, *, complete: bool = False) -> bool:
    """Whether the reference's files exist and belong to this reference: its algorithm and spp, seeds
    that are its first runs' (all ``runs`` of them with ``complete``), a sound mean, a variance file
    of the mean's shape. Sets ``r.mean`` when they do."""
    import json

    import numpy as np

    folder = out / REFERENCES_FOLDER
    names = reference_files(r.scene.slug)
    try:
        meta = json.loads((folder / names["meta"]).read_text(encoding="utf-8"))
        n = int(meta["runs"])
        ok = (meta.get("format") == REFERENCE_FORMAT and meta.get("format_version") == REFERENCE_FORMAT_VERSION
              and meta.get("algorithm") == r.algorithm.name and int(meta.get("spp")) == r.spec.spp
              and 2 <= n <= len(r.seeds) and list(meta.get("seeds")) == r.seeds[:n]
              and meta.get("mean") == names["mean"] and meta.get("variance") == names["variance"]
              and meta.get("variance_luminance") == names["variance_luminance"]
              and (n == len(r.seeds) or not complete))
        if ok:
            ok = _exr_problem(folder / names["mean"], None, resolution) is None
        if ok:
            variance = np.load(folder / names["variance"], mmap_mode="r")
            lum = np.load(folder / names["variance_luminance"], mmap_mode="r")
            ok = (variance.ndim == 3 and variance.dtype == lum.dtype == np.float64
                  and lum.shape == variance.shape[:2] == tuple(meta["shape"][:2])
                  and (resolution is None or variance.shape[:2] == (resolution[1], resolution[0])))
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        ok = False
    if ok:
        r.mean = _reference_relpath(r.scene)
    return bool(ok)


def _write_reference(out: Path, man: Manifest, study: Study, r: _Reference, summary: GenerateSummary) -> None:
    """The mean of the reference's runs, the per-pixel variance of that mean and what it is, written
    atomically beside each other, then made the scene's reference in the manifest.

    Accumulated in float64, two passes: ``mean = sum(x) / M``, ``variance = sum((x - mean)**2) /
    (M - 1) / M`` (the unbiased sample variance of the runs, over M: the variance of their mean),
    per channel and for the luminance ``Y`` (:func:`lterror.ensemble.luminance`; the channels'
    noise is correlated, so Y's variance is not a sum of theirs).
    A run that does not decode is turned back into a failed run (rendered again, with its seed,
    by the next ``generate``) and the reference is not written.
    """
    import json

    import numpy as np

    from lterror.ensemble import luminance
    from lterror.errors import InputError
    from lterror.io import read_image, write_exr
    from lterror.io.atomic import atomic_path, atomic_write_text

    s = r.scene
    rows = {row["idx"]: row for row in man.reference_runs(scene=s.name, status="done")}
    rows = [rows.get(idx) for idx in range(r.spec.runs)]
    if any(row is None or row["seed"] != r.seeds[i] for i, row in enumerate(rows)):
        return  # not all done (cannot happen when called), or not this study's: leave it
    m = len(rows)

    def read(row) -> np.ndarray | None:
        try:
            return read_image(out / row["path"]).astype(np.float64)
        except InputError as exc:
            man.forget_reference_run(s.name, row["idx"], reason=f"{row['path']}: does not decode: {exc}")
            summary.failed.append({"scene": s.name, "algorithm": r.algorithm.name, "idx": row["idx"],
                                   "seed": row["seed"], "attempts": row["attempts"], "reference": True,
                                   "error": f"{row['path']} does not decode ({exc}); the next `lterror generate` "
                                            "renders it again with its seed"})
            return None

    total = None
    for row in rows:
        x = read(row)
        if x is None:
            return
        if total is not None and x.shape != total.shape:
            raise StudyError(f"{out / row['path']}: {x.shape[1]}x{x.shape[0]}x{x.shape[2]} pixels, but the "
                             f"reference's first run has {total.shape[1]}x{total.shape[0]}x{total.shape[2]}; "
                             "the renderer does not render a fixed size")
        total = x if total is None else total + x
    mean = total / m
    mean_y = luminance(mean)  # the mean of the runs' luminances (Y is linear)
    squares, squares_y = np.zeros_like(mean), np.zeros_like(mean_y)
    for row in rows:
        x = read(row)
        if x is None:
            return
        squares += (x - mean) ** 2
        squares_y += (luminance(x) - mean_y) ** 2
    variance = squares / (m - 1) / m
    variance_y = squares_y / (m - 1) / m

    folder = out / REFERENCES_FOLDER
    names = reference_files(s.slug)
    versions = sorted({row["renderer_version"] for row in rows if row.get("renderer_version")})
    meta = {
        "format": REFERENCE_FORMAT, "format_version": REFERENCE_FORMAT_VERSION,
        "study": study.name, "scene": s.name, "algorithm": r.algorithm.name, "spp": r.spec.spp, "runs": m,
        "seeds": [int(row["seed"]) for row in rows], "seconds": [row["seconds"] for row in rows],
        "spp_rendered": [row["spp"] for row in rows],
        "run_paths": [row["path"] for row in rows],
        "mean": names["mean"], "variance": names["variance"], "variance_luminance": names["variance_luminance"],
        "variance_of": "the mean: the unbiased sample variance of the runs (divided by runs - 1), divided by runs; "
                       "per channel (variance, H x W x C) and of the luminance Y = 0.212671 R + 0.715160 G + "
                       "0.072169 B (variance_luminance, H x W)",
        "shape": list(mean.shape),
        "renderer": r.algorithm.renderer,
        "renderer_version": versions[0] if len(versions) == 1 else (versions or None),
        "timestamp": now_utc(),
    }
    # the record goes first and comes back last: a kill in between leaves no record claiming that
    # the files are of other runs (a reference without its record is written again on resume)
    man.set_scene_reference(s.name, None)
    (folder / names["meta"]).unlink(missing_ok=True)
    write_exr(folder / names["mean"], mean.astype(np.float32))
    for key, array in (("variance", variance), ("variance_luminance", variance_y)):
        with atomic_path(folder / names[key]) as tmp, open(tmp, "wb") as fh:
            np.save(fh, array)
    atomic_write_text(folder / names["meta"], json.dumps(meta, indent=2) + "\n")  # last: the files are complete
    r.mean = _reference_relpath(s)
    r.written = True
    man.set_scene_reference(s.name, r.mean)
