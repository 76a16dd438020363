"""A whole study directory: every (scene, algorithm) analysed into ``DIR/descriptors``."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from lterror.analysis.driver import analyze
from lterror.analysis.inputs import check_folder
from lterror.descriptor import Descriptor
from lterror.errors import InputError
from lterror.io.runsets import Run
from lterror.studydir import StudyDir


def analyze_study(study_dir: str | os.PathLike, *, out: str | os.PathLike | None = None,
                  progress: bool = False, **options) -> list[Descriptor]:
    """Analyse every (scene, algorithm) of a study directory made by ``lterror generate``.

    Descriptors are written to ``out`` (default ``STUDY_DIR/descriptors``) as
    ``<scene slug>/<algorithm slug>.{npz,json}`` (:func:`lterror.naming.pair_path`, the rule of the
    runs' folders); ``options`` are those of :func:`analyze`. A scene with a reference image in
    the study is analysed against it unless ``reference=`` is given. A pair with fewer than two
    finished runs is left out with a warning naming it, and a pair with fewer finished runs than
    the study asks for (a study still being generated) is analysed with a warning saying so.
    """
    from lterror.errors import warn
    from lterror.manifest import Manifest

    study = StudyDir(study_dir)
    root, mpath = study.root, study.manifest_path
    if not mpath.is_file():
        found = StudyDir.containing(root)
        raise InputError(f"{root}: not a study directory (no {StudyDir.MANIFEST})"
                         + (f"; the study is {found.root}" if found else
                            "; make one with `lterror generate STUDY.toml --out DIR`"))
    out = study.descriptors if out is None else Path(out)
    check_folder(out, "out", create=True)
    with Manifest(mpath) as manifest:
        pairs = manifest.pairs()
        wanted = int(manifest.study_value("runs") or 0)
        rows_of = {pair: sorted(manifest.runs(scene=pair[0], algorithm=pair[1], status="done"),
                                key=lambda r: r["idx"]) for pair in pairs}
        references = {scene: _study_reference(manifest, root, scene) for scene, _ in pairs}
    results, left_out = [], []
    for scene, algorithm in pairs:
        rows = rows_of[(scene, algorithm)]
        if len(rows) < 2:
            left_out.append(f"{scene}/{algorithm} ({len(rows)} finished run{'s' if len(rows) != 1 else ''})")
            continue
        if len(rows) < wanted:
            warn(f"{scene}/{algorithm}: {len(rows)} of {wanted} runs are finished; its descriptor describes "
                 "those (run `lterror generate` again to finish the study, then analyse again)")
        mixed = mixed_host_speeds(rows)
        if mixed:
            warn(f"{scene}/{algorithm}: its runs come from hosts whose time per sample differs by more than "
                 f"{HOST_SPEED_TOLERANCE:.0%} ({mixed}); its per-second figures (time_per_sample, the errors "
                 "normalised to one second) then mix machines: render an ensemble on one kind of node, or "
                 "compare by spp")
        runs = [Run(root / r["path"], float(r["spp"]), float(r["seconds"]),
                    None if r.get("seed") is None else int(r["seed"])) for r in rows]
        opts = dict(options)
        if opts.get("reference") is None and references[scene] is not None:
            opts["reference"] = references[scene]
        desc = analyze(runs, name=algorithm, progress=progress, **opts)
        desc = dataclasses.replace(desc.labelled(scene=scene, algorithm=algorithm, source=str(root.resolve())),
                                   study_facts=study_facts(rows), runs=_relative(desc.runs, root),
                                   dropped_runs=_relative(desc.dropped_runs, root))
        desc.save(out)
        _remove_superseded(out, desc)
        results.append(desc)
    if not results:
        raise InputError(f"{mpath}: no (scene, algorithm) of the study has two finished runs yet; run "
                         "`lterror generate` first")
    if left_out:
        warn(f"left out, with fewer than the 2 finished runs the method needs: {', '.join(left_out)}; run "
             "`lterror generate` again to render them")
    return results


def _relative(records: list[dict], root: Path) -> list[dict]:
    """Run records with paths relative to the study (POSIX), as the manifest has them: a moved
    study still finds its runs (:func:`lterror.descriptor.load` resolves them against it)."""
    return [{**r, "path": Path(r["path"]).relative_to(root).as_posix()} for r in records]


#: the algorithm facts a backend records in each run's ``extra`` (RenderBackend.facts)
FACT_KEYS = ("integrator", "sampler", "sampler_kind", "consistent_biased")


def study_facts(rows: list[dict]) -> dict:
    """What the report says of a pair's runs, from their manifest rows, so that the descriptor
    alone is enough: renderers with versions, the distinct algorithm facts, threads and hosts."""
    def distinct(values):
        return sorted({v for v in values if v not in (None, "")}, key=str)

    facts = []
    for r in rows:
        extra = r.get("extra") or {}
        f = {k: extra[k] for k in FACT_KEYS if k in extra}
        if f and f not in facts:
            facts.append(f)
    return {"renderers": distinct(r.get("renderer") for r in rows),
            "renderer_versions": distinct(r.get("renderer_version") for r in rows),
            "facts": facts, "threads": distinct(r.get("threads") for r in rows),
            "hosts": distinct(r.get("host") for r in rows)}


def _remove_superseded(out: Path, desc: Descriptor) -> None:
    """Remove this pair's descriptor files in the flat ``<scene>--<algorithm>`` naming of lterror
    before 0.2, which two pairs could share; only files whose JSON names this very pair go."""
    from lterror.descriptor import load
    from lterror.naming import slugify

    old = out / slugify(f"{desc.scene}--{desc.name}")
    for ch in ("", *(f"-{c}" for c in desc.channels)):
        jpath, npath = old.with_name(old.name + ch + ".json"), old.with_name(old.name + ch + ".npz")
        if not jpath.is_file():
            continue
        try:
            prior = load(jpath)
        except InputError:
            continue
        if (prior.scene, prior.algorithm, prior.name) == (desc.scene, desc.algorithm, desc.name):
            jpath.unlink()
            npath.unlink(missing_ok=True)


def _study_reference(manifest, root: Path, scene: str) -> Path | None:
    """The reference image the study file gives for ``scene``, if any."""
    for info in manifest.pair_info():
        if info.get("scene") == scene and info.get("reference"):
            ref = Path(info["reference"])
            return ref if ref.is_absolute() else root / ref
    return None


#: the spread of the hosts' mean time per sample over which analyze_study warns
HOST_SPEED_TOLERANCE = 0.10


def mixed_host_speeds(rows: list[dict], tolerance: float = HOST_SPEED_TOLERANCE) -> str | None:
    """The hosts' mean time per sample (``seconds / spp`` of their runs) where the slowest
    exceeds the fastest by more than ``tolerance`` (a study rendered on a cluster of unequal
    nodes), as ``"host: 1.23e-03 s (n runs), ..."``; None where they agree or there is one host."""
    per_host: dict[str, list[float]] = {}
    for r in rows:
        if r.get("host") and r.get("spp") and r.get("seconds") is not None:
            per_host.setdefault(str(r["host"]), []).append(float(r["seconds"]) / float(r["spp"]))
    if len(per_host) < 2:
        return None
    mean = {h: sum(v) / len(v) for h, v in per_host.items()}
    if max(mean.values()) <= (1 + tolerance) * min(mean.values()):
        return None
    return ", ".join(f"{h}: {mean[h]:.3g} s per sample ({len(per_host[h])} runs)"
                     for h in sorted(mean, key=mean.get))
