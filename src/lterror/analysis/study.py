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
from lterror.render.base import FACT_KEYS
from lterror.naming import rung_of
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
    Every rung of a budget ladder is a pair of its own, so gets its own descriptor, with its
    ``rung`` recorded (:func:`rung_record`).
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
        every_row = manifest.runs(status=None)
        rows_of = {pair: sorted((r for r in every_row if (r["scene"], r["algorithm"]) == pair
                                 and r["status"] == "done"), key=lambda r: r["idx"]) for pair in pairs}
        failed_of = {pair: sum(1 for r in every_row if (r["scene"], r["algorithm"]) == pair
                               and r["status"] != "done") for pair in pairs}
        references = {scene: _study_reference(manifest, root, scene) for scene, _ in pairs}
        study = {"text": manifest.study_text(), "created": manifest.study_value("created"),
                 "updated": manifest.study_value("updated")}
        info = {(p["scene"], p["algorithm"]): p for p in manifest.pair_info()}
    tables = _algorithm_tables(study["text"])
    # the algorithms with a budget ladder, per scene: those whose rungs are pairs of the study
    ladders = {scene: {rung_of(a)[0] for sc, a in pairs if sc == scene and rung_of(a) is not None}
               for scene, _ in pairs}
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
                                   study_facts=study_facts(
                                       rows, table=tables.get((rung_of(algorithm) or (algorithm,))[0]), order=pairs.index((scene, algorithm)),
                                       failed=failed_of[(scene, algorithm)], study=study),
                                   runs=_relative(desc.runs, root),
                                   dropped_runs=_relative(desc.dropped_runs, root),
                                   rung=rung_record(algorithm, rows, ladders[scene], info.get((scene, algorithm))))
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
    study still finds its runs (:func:`lterror.descriptor.load` resolves them against it). A run
    recorded outside the study keeps its absolute path."""
    out = []
    for r in records:
        path = Path(r["path"])
        if path.is_relative_to(root):
            path = path.relative_to(root)
        out.append({**r, "path": path.as_posix()})
    return out


def study_facts(rows: list[dict], *, table: dict | None = None, order: int | None = None,
                failed: int = 0, study: dict | None = None) -> dict:
    """What the report says of a pair's runs, so that the descriptor alone is enough.

    Parameters
    ----------
    rows : list of dict
        The pair's finished runs as the manifest has them.
    table : dict, optional
        The pair's ``[[algorithm]]`` table of the study file: where runs of an older lterror
        recorded no facts (:meth:`RenderBackend.facts`), the facts come from their backend applied
        to the table and to what each run recorded (its integrator and sampler).
    order : int, optional
        The pair's position in the study (the report's section and row order).
    failed : int
        The pair's runs that did not finish.
    study : dict, optional
        The study's ``text`` (its TOML), ``created`` and ``updated`` times.

    Returns
    -------
    dict
        ``renderers``, ``renderer_versions``, ``facts`` (the distinct facts of the runs), ``threads``,
        ``hosts``, ``order``, ``runs_failed`` and ``study``.
    """
    def distinct(values):
        return sorted({v for v in values if v not in (None, "")}, key=str)

    table = dict(table or {})
    facts = []
    for r in rows:
        f = _run_facts(r, table)
        if f is not None and f not in facts:
            facts.append(f)
    if not facts and table:  # the runs recorded nothing: the study table's facts
        f = _backend_facts(table.get("renderer"), table)
        if f is not None:
            facts.append(f)
    return {"renderers": distinct(r.get("renderer") for r in rows),
            "renderer_versions": distinct(r.get("renderer_version") for r in rows),
            "facts": facts, "threads": distinct(r.get("threads") for r in rows),
            "hosts": distinct(r.get("host") for r in rows), "order": order, "runs_failed": int(failed),
            "study": dict(study or {})}


def _run_facts(run: dict, table: dict) -> dict | None:
    """A run's facts: those its ``extra`` records or, for a run of an older lterror, its backend's
    facts of the integrator and sampler it recorded (over its ``[[algorithm]]`` table; None: it
    recorded neither)."""
    extra = run.get("extra") or {}
    if "sampler_kind" in extra or "consistent_biased" in extra:
        return {k: extra.get(k) for k in FACT_KEYS}
    recorded = {k: extra[k] for k in ("integrator", "sampler") if isinstance(extra.get(k), str)}
    if not recorded:
        return None
    return (_backend_facts(run.get("renderer"), {**table, **recorded})
            or {**dict.fromkeys(FACT_KEYS), **recorded})


def _backend_facts(renderer, options: dict) -> dict | None:
    """The backend's facts of an [[algorithm]] table (None: the renderer is not one lterror knows)."""
    from lterror.errors import LterrorError
    from lterror.render import BACKENDS, get_backend

    if not isinstance(renderer, str) or renderer not in BACKENDS:
        return None
    try:
        return get_backend(renderer).facts(dict(options))
    except (LterrorError, ImportError, AttributeError, TypeError):
        return None


def _algorithm_tables(text: str | None) -> dict[str, dict]:
    """The study file's ``[[algorithm]]`` tables by name (nothing for an unreadable file)."""
    try:
        from lterror.study import tomllib

        tables = tomllib.loads(text or "").get("algorithm", [])
    except (ValueError, ImportError):
        return {}
    return {t["name"]: t for t in (tables if isinstance(tables, list) else [])
            if isinstance(t, dict) and isinstance(t.get("name"), str)}


def rung_record(algorithm: str, rows: list[dict], ladders: set[str], info: dict | None) -> dict | None:
    """The descriptor's ``rung`` of a ladder's rung (None for an algorithm without a ladder):
    ``ladder``, ``multiple``, ``spp`` (mean rendered), ``target_seconds`` and ``seconds``, the
    measured mean seconds per run of these runs (the T of the convergence fit)."""
    rung = rung_of(algorithm)
    if rung is None and algorithm not in ladders:
        return None
    ladder, multiple = rung if rung is not None else (algorithm, 1)
    return {"ladder": ladder, "multiple": multiple,
            "spp": float(sum(float(r["spp"]) for r in rows) / len(rows)),
            "target_seconds": None if info is None else info.get("target_seconds"),
            "seconds": float(sum(float(r["seconds"]) for r in rows) / len(rows))}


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
