"""Descriptors that grow: ``lterror analyze RUNS --add-to DESCRIPTOR`` (issue 15).

With a reference, every quantity of the descriptor is a sum over runs (:class:`lterror.ensemble.
ErrorAccumulator`), so a descriptor that keeps its accumulators' state (the NPZ's ``state_*``
names, METHOD.md section 6 allows added names) takes new runs without its old runs being read: the
new runs are accumulated with indices following the old ones and merged into the restored state,
and the descriptor is finished as :func:`lterror.analysis.driver.analyze` finishes one. The result
equals the analysis of the old runs followed by the new ones (that order, also for the bootstrap
interval and the bias groups) up to float rounding.

The new runs must belong to the same ensemble, and each mismatch is refused with a message: the
same reference (by the SHA-256 of its content), region, error kind, channels, image size, tiles and
algorithm (name and, for a study's runs, the backend's recorded facts), and no file or seed that is
already in the descriptor. Without a reference the mean of the runs, and so every error, changes
with each run: the old runs are read again if they are all still there, else the growth is refused.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from lterror.analysis.kernel import with_single_threaded_blas
from lterror.errors import InputError, warn
from lterror.io.runsets import Run


def reference_digest(reference) -> str | None:
    """SHA-256 of a reference file's bytes (of an array's dtype, shape and bytes); None without one."""
    if reference is None:
        return None
    if isinstance(reference, np.ndarray):
        h = hashlib.sha256(f"{reference.dtype.str}{reference.shape}".encode())
        h.update(np.ascontiguousarray(reference).tobytes())
        return h.hexdigest()
    h = hashlib.sha256()
    with open(reference, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# -- the accumulators' state in the NPZ --------------------------------------------------------------

#: the array attributes of an :class:`lterror.ensemble.ErrorAccumulator` its state holds (where set)
_ARRAYS = ("sum_e2", "sum_e2_mu", "shift_d", "sum_d", "group_sum_d", "group_q", "group_count", "sum_e4",
           "sum_power", "sum_tiles", "sum_dd")

def state_arrays(total, channel: str, *, copy: bool = True, result=None) -> dict[str, np.ndarray]:
    """The state of ``total`` (a :class:`lterror.analysis.kernel.Partial`) for one channel's NPZ: its
    error accumulator's sums and per-run values (by run index), and on the Y channel the mean image's
    sum and the runs' luminance sums and non-finite counts. With ``copy=False`` the sums are
    shared with ``total`` (for a caller that is done with it: 70 MB at 512^2 and N = 400).
    ``result``: the accumulator's :meth:`~lterror.ensemble.ErrorAccumulator.finalize` result,
    whose MSE-versus-N curves are then not made again."""
    acc = total.errors[channel]
    index = sorted(acc.run_mse)
    st = {"run_index": np.array(index, dtype=np.int64), "run_mse": np.array([acc.run_mse[i] for i in index]),
          "run_spectrum": np.stack([acc.run_spectrum[i] for i in index]),
          "shift": np.float64(acc.shift), "groups": np.int64(acc.groups), "curves": np.int64(bool(acc.curves)),
          "sum_q": np.float64(acc.sum_q)}
    for key in _ARRAYS:
        value = getattr(acc, key)
        if value is not None:
            st[key] = value
    if acc.has_curve_sums:
        # the curves compactly: the runs' sums up to the last bin's end and the points before it
        curves = None if result is None else {key: getattr(result, key) for key in
                                              ("mse_vs_n_k", "mse_vs_n_proxy", "mse_vs_n_naive")}
        last, total_d, total_q, count, (k, proxy, naive) = acc.compact_curves(curves)
        st.update(bin_index=np.array([last], dtype=np.int64), bin_sum_d=total_d[None], bin_q=np.array([total_q]),
                  bin_count=np.array([count], dtype=np.int64), curve_k=k, curve_proxy=proxy, curve_naive=naive)
    if channel == "Y":
        sums = sorted(total.sums)
        bad = sorted(total.nonfinite)
        st.update(mean_total=total.mean.total, mean_count=np.int64(total.mean.count),
                  mean_planar=np.int64(bool(getattr(total.mean, "planar", False))),
                  luminance_index=np.array(sums, dtype=np.int64), luminance_sum=np.array([total.sums[i] for i in sums]),
                  nonfinite_index=np.array(bad, dtype=np.int64),
                  nonfinite_count=np.array([total.nonfinite[i] for i in bad], dtype=np.int64))
    return {k: np.array(v) if copy else np.asarray(v) for k, v in st.items()}


def _restore_accumulator(st: dict, context, tiles):
    from lterror.ensemble import ErrorAccumulator

    acc = ErrorAccumulator(context, groups=int(st["groups"]), curves=bool(int(st["curves"])), tiles=tiles)
    acc.shift, acc.sum_q = float(st["shift"]), float(st["sum_q"])
    for key in _ARRAYS:
        if key in st:
            setattr(acc, key, np.array(st[key]))
    if "bin_index" in st:
        for j, b in enumerate(st["bin_index"]):
            b = int(b)
            acc.bin_sum_d[b], acc.bin_q[b], acc.bin_count[b] = (np.array(st["bin_sum_d"][j]), float(st["bin_q"][j]),
                                                                int(st["bin_count"][j]))
    if "curve_k" in st:  # the compact form (older descriptors keep every bin)
        acc.curve_prefix = tuple(np.array(st[key], dtype=np.float64) for key in ("curve_k", "curve_proxy", "curve_naive"))
    for j, i in enumerate(st["run_index"]):
        acc.run_mse[int(i)] = float(st["run_mse"][j])
        acc.run_spectrum[int(i)] = np.array(st["run_spectrum"][j])
    return acc


def _restore(d, plan, contexts):
    from lterror.analysis.kernel import Partial
    from lterror.ensemble import MeanAccumulator

    st = d.state
    mean = MeanAccumulator(plan.shape, count=int(st["mean_count"]), total=np.array(st["mean_total"]),
                           planar=bool(int(st.get("mean_planar", 0))))
    part = Partial(mean, sums={int(i): float(v) for i, v in zip(st["luminance_index"], st["luminance_sum"])},
                   nonfinite={int(i): int(c) for i, c in zip(st["nonfinite_index"], st["nonfinite_count"])})
    subs = {"Y": d, **d.channels}
    for ch in plan.planes:
        if subs[ch].state is None:
            raise InputError(f"descriptor {d.name!r}: the {ch} channel's descriptor has no accumulator state; analyse "
                             "all runs again")
        part.errors[ch] = _restore_accumulator(subs[ch].state, contexts[ch], plan.tiles if ch == "Y" else None)
    return part


# -- the checks ------------------------------------------------------------------------------------

def _refuse(path, what: str) -> None:
    raise InputError(f"{path}: cannot add these runs: {what}")


def _old_path(d, record: dict) -> Path:
    p = Path(record["path"])
    if not p.is_absolute() and d.source:
        alt = Path(d.source) / p
        if alt.exists() or not p.exists():
            return alt
    return p


#: keys of an [[algorithm]] table that set its budget, not the algorithm
_BUDGET_KEYS = ("name", "spp", "target_seconds", "timeout")


def _study_record(runs: Sequence[Run]) -> dict | None:
    """What a study says of runs that lie in it (None if they do not, or not all of them): the
    algorithms their manifest rows name, those algorithms' [[algorithm]] tables without the budget
    keys, and the renderers and backend facts of the rows (:func:`lterror.analysis.study.study_facts`)."""
    import tomllib

    from lterror.analysis.study import study_facts
    from lterror.manifest import Manifest
    from lterror.studydir import StudyDir

    if not runs or runs[0].array is not None:
        return None
    study = StudyDir.containing(Path(runs[0].path).resolve().parent)
    if study is None or not study.manifest_path.is_file():
        return None
    with Manifest(study.manifest_path) as manifest:
        by_path = {(study.root / r["path"]).resolve(): r for r in manifest.runs(status="done")}
        text = manifest.study_text()
    rows = [by_path.get(Path(r.path).resolve()) for r in runs]
    if any(r is None for r in rows):
        return None
    try:
        tables = {t.get("name"): t for t in tomllib.loads(text or "").get("algorithm", [])}
    except tomllib.TOMLDecodeError:
        tables = {}
    names = sorted({r["algorithm"] for r in rows})
    facts = study_facts(rows)
    return {"algorithms": names, "renderers": facts["renderers"], "facts": facts["facts"],
            "settings": {n: {k: v for k, v in tables.get(n, {}).items() if k not in _BUDGET_KEYS} for n in names}}


def _check_settings(path, d, old_runs: Sequence[Run], runs: Sequence[Run], name: str | None) -> None:
    """The same algorithm: its name, and for a study's runs the algorithm they were rendered by, its
    settings in the study file, the renderers and the backend's recorded facts (compared with the
    old runs' study where it can still be read, else with what the descriptor recorded)."""
    if name is not None and name != d.name:
        _refuse(path, f"they are named {name!r}, the descriptor describes {d.name!r} (the algorithm must be the same)")
    new = _study_record(runs)
    if new is None:
        return
    old = _study_record(old_runs) or {"algorithms": [d.algorithm] if d.algorithm else None,
                                      **{k: (d.study_facts or {}).get(k) for k in ("renderers", "facts")}}
    if old.get("algorithms") and new["algorithms"] != old["algorithms"]:
        _refuse(path, f"they are runs of {', '.join(map(repr, new['algorithms']))} of their study, its runs of "
                      f"{', '.join(map(repr, old['algorithms']))} (the algorithm must be the same)")
    for key in ("settings", "renderers", "facts"):
        if old.get(key) and new[key] and new[key] != old[key]:
            _refuse(path, f"their algorithm settings differ: {key} {new[key]} against {old[key]} for its runs")


def _check_runs(path, d, runs: Sequence[Run]) -> None:
    """No file or seed already in the descriptor."""
    from lterror.analysis.inputs import refuse_repeated_runs

    refuse_repeated_runs(runs)
    old = [*d.runs, *d.dropped_runs]
    old_files = {os.path.realpath(_old_path(d, r)): r["path"] for r in old}
    old_seeds = {r["seed"]: r["path"] for r in d.runs if r.get("seed") is not None}
    for run in runs:
        if run.array is None and os.path.realpath(run.path) in old_files:
            _refuse(path, f"{run.path} is already one of its runs")
        if run.seed is not None and run.seed in old_seeds:
            _refuse(path, f"{run.path} has seed {run.seed}, the seed of its run {old_seeds[run.seed]}: runs must be "
                          "independent")


def _given(option: str, value, recorded, path) -> None:
    if value is not None and value != recorded:
        _refuse(path, f"{option} {value!r} differs from the descriptor's {recorded!r}; new runs are analysed the "
                      "way the descriptor was")


# -- growing ---------------------------------------------------------------------------------------

@with_single_threaded_blas
def add_runs(descriptor: str | os.PathLike, runs, *, reference=None, relative: bool | None = None,
             region: str | None = None, channels: str | None = None, tiles: int | None = None,
             spp=None, seconds=None, name: str | None = None, out: str | os.PathLike | None = None,
             drop_nonfinite_runs: bool | None = None, workers: int | None = None, progress: bool = False,
             cache_dir=None):
    """Fold new runs into a saved descriptor without reading its old runs (with a reference).

    Parameters
    ----------
    descriptor : path
        ``NAME.json`` (or ``.npz``) written by :func:`lterror.analyze` with a reference.
    runs
        The new runs, as :func:`lterror.analyze` takes them; they follow the old runs in order.
    reference : path, optional
        Default: the descriptor's reference; given, its content must be the same (SHA-256).
    relative, region, channels, tiles, name, drop_nonfinite_runs : optional
        Default: the descriptor's; given, they must be the same.
    out : path, optional
        Folder to save into; default: the descriptor's own folder (the descriptor is replaced).

    Returns
    -------
    Descriptor
        Equal to the analysis of the old runs followed by the new ones, to float rounding.

    Raises
    ------
    InputError
        Each mismatch (reference content, region, error kind, channels, size, tiles, algorithm, a
        file or seed already counted), a descriptor without state, or one without a reference whose
        old runs cannot all be read again.
    """
    from lterror.analysis.driver import (
        ThreadDriver,
        _advancer,
        _progress,
        analyze,
        finish,
    )
    from lterror.analysis.inputs import as_runs, reference_pixels, refuse_identical_runs
    from lterror.analysis.kernel import Partial, Plan
    from lterror.analysis.statistics import reference_noise
    from lterror.descriptor import load
    from lterror.ensemble import MeanAccumulator, plane
    from lterror.region import Region
    from lterror.spectrum import TileSpectra, annular_operator, radial_operator

    path = Path(descriptor)
    d = load(path)
    jpath = path.with_suffix(".json") if path.suffix in (".json", ".npz") else path.with_name(path.name + ".json")
    target = Path(out) if out is not None else jpath.parent
    stem = None if out is not None else jpath.stem
    recorded_channels = "rgb" if d.channels else "y"
    _given("--relative", relative, d.error == "relative", path)
    _given("--region", region, (d.region or {}).get("mode", "center"), path)
    _given("--channels", None if channels is None else str(channels).lower(), recorded_channels, path)
    _given("--tiles", tiles, int(d.tiles), path)
    _given("--drop-nonfinite-runs", drop_nonfinite_runs, bool(d.drop_nonfinite_runs), path)
    new_runs = as_runs(runs, reference=reference, spp=spp, seconds=seconds)
    if not new_runs:
        _refuse(path, "no new runs were given")
    _check_runs(path, d, new_runs)
    old_runs = [Run(Path(r["path"]), float(r["spp"]), float(r["seconds"]), r.get("seed")) for r in d.runs]
    _check_settings(path, d, [dataclasses.replace(r, path=_old_path(d, r.as_dict())) for r in old_runs], new_runs, name)

    options = dict(relative=d.error == "relative", region=(d.region or {}).get("mode", "center"),
                   channels=recorded_channels, tiles=int(d.tiles), drop_nonfinite_runs=bool(d.drop_nonfinite_runs),
                   workers=workers, progress=progress, cache_dir=cache_dir)
    if str(d.reference) == "mean":
        gone = [str(_old_path(d, r.as_dict())) for r in old_runs if not _old_path(d, r.as_dict()).is_file()]
        if gone:
            _refuse(path, f"it has no reference, so its mean (and every error) changes with each new run, and "
                          f"{len(gone)} of its {len(old_runs)} runs cannot be read again ({gone[0]} ...); analyse all "
                          "runs together, or analyse against a reference image (--reference) to make it growable")
        warn(f"{path}: no reference: the mean changes with each run, so its {len(old_runs)} runs are read again")
        old = [dataclasses.replace(r, path=_old_path(d, r.as_dict())) for r in old_runs]
        grown = analyze(old + list(new_runs), name=d.name, **options)
        return _save(_labels(grown, d), target, stem)

    ref = reference if isinstance(reference, np.ndarray) else Path(reference if reference is not None else d.reference)
    if isinstance(ref, Path) and not ref.is_absolute() and not ref.is_file() and d.source:
        ref = Path(d.source) / ref
    if isinstance(ref, Path) and not ref.is_file():
        _refuse(path, f"its reference {ref} is not there; give it with --reference")
    if d.reference_sha256 is None or d.state is None:
        _refuse(path, "it keeps no accumulator state (written by an earlier lterror); analyse all runs again")
    if reference_digest(ref) != d.reference_sha256:
        _refuse(path, f"the reference {ref} is not the one it was analysed against (its content differs: SHA-256 "
                      f"{reference_digest(ref)[:12]}... against {d.reference_sha256[:12]}...)")
    first = new_runs[0].read()
    shape = tuple(np.shape(d.mean_image))
    if first.shape != shape:
        _refuse(path, f"{new_runs[0].path} is {first.shape[1]}x{first.shape[0]}x{first.shape[2]}, its runs are "
                      f"{shape[1]}x{shape[0]}x{shape[2]} (the same size and channels are needed)")
    reg = Region.of(shape[0], shape[1], options["region"])
    if reg.as_dict() != d.region:
        _refuse(path, f"the region of {shape[1]}x{shape[0]} runs would be {reg.as_dict()}, not the descriptor's {d.region}")

    n_old = int(d.inputs if d.inputs is not None else len(d.runs) + len(d.dropped_runs))
    kept_old = [int(i) for i in d.state["run_index"]]
    placeholders: list[Run] = [Run(Path("(dropped)"), 1.0, 1.0) for _ in range(n_old)]
    for j, i in enumerate(kept_old):
        placeholders[i] = old_runs[j]
    for rec, i in zip(d.dropped_runs, d.state["nonfinite_index"]):
        placeholders[int(i)] = Run(Path(rec["path"]), 1.0, 1.0)
    run_list = placeholders + list(new_runs)
    operator = radial_operator(reg.height) if reg.mode == "center" else annular_operator(reg.height, reg.width)
    plan = Plan(runs=tuple(run_list), shape=shape, region=reg,
                planes=("Y", *(("R", "G", "B") if d.channels else ())), relative=d.error == "relative",
                operator=operator, with_reference=True,
                tiles=TileSpectra.of(reg.height, reg.width, int(d.tiles)) if d.tiles else None)
    ref_img = reference_pixels(ref)
    ref_planes = {ch: plane(ref_img[reg.rows, reg.cols], ch) for ch in plan.planes}
    ref_noise = reference_noise(ref, shape[:2], plan.planes, (reg.rows, reg.cols))
    contexts = plan.contexts(ref_planes)
    total = _restore(d, plan, contexts)

    driver = ThreadDriver(workers or os.cpu_count() or 1)
    indices = list(range(n_old, len(run_list)))
    with _progress(progress) as bar:
        advance = _advancer(bar, "decoding", len(indices))
        parts = driver.decode(plan, indices, contexts=contexts, progress=advance)
    fresh = Partial(MeanAccumulator(shape, planar=total.mean.planar), errors=plan.accumulators(contexts))
    for part in parts:
        fresh.merge(part)
    total.merge(fresh)
    refuse_identical_runs(run_list, total.sums)
    bad = [i for i in indices if i in total.nonfinite]
    if bad and not d.drop_nonfinite_runs:
        _refuse(path, "; ".join(f"{run_list[i].path}: {total.nonfinite[i]} pixels are NaN or Inf" for i in bad[:5])
                + " (the descriptor was analysed without --drop-nonfinite-runs)")
    kept = kept_old + [i for i in indices if i not in total.nonfinite]

    extremes, missing = _extremes(d, plan, total, run_list, kept, contexts["Y"])
    grown = finish(plan, total, run_list, kept, name=d.name, reference=d.reference if reference is None else reference,
                   ref_planes=ref_planes, ref_noise=ref_noise, contexts=contexts,
                   drop_nonfinite_runs=bool(d.drop_nonfinite_runs), extremes=extremes)
    grown = dataclasses.replace(grown, run_errors_missing=missing or None)
    return _save(_labels(grown, d), target, stem)


def _extremes(d, plan, total, run_list, kept, context) -> tuple[dict, list[str]]:
    """The best, median and worst runs' error images of the grown ensemble: a new run is read; an
    old one is read again if it is still there, else taken from the descriptor's stored images
    (rescaled to the new time per sample) if it was one of those, else NaN and named in the list."""
    from lterror.analysis.statistics import extreme_runs
    from lterror.ensemble import plane

    acc = total.errors["Y"]
    m = [acc.run_mse[i] for i in kept]
    picks = extreme_runs(m)
    kept_runs = [run_list[i] for i in kept]
    tau = float(np.mean([r.seconds / r.spp for r in kept_runs]))
    n_old = len(d.runs)
    stored = {} if d.run_errors is None else {int(j): np.asarray(img) for j, img in
                                               zip(d.run_errors_index, d.run_errors)}
    images, missing = [], []
    for j in picks:
        run = kept_runs[j]
        source = _old_path(d, run.as_dict()) if j < n_old else run.path
        try:
            pixels = np.asarray(run.read() if j >= n_old else Run(source, run.spp, run.seconds).read(),
                                dtype=np.float64)
            region = pixels[plan.region.rows, plan.region.cols]
            images.append((context.error(plane(region, "Y"), run.spp) * math.sqrt(tau)).astype(np.float32))
        except (InputError, OSError):
            if j in stored:
                scale = math.sqrt(tau / float(d.time_per_sample))
                images.append((stored[j].astype(np.float64) * scale).astype(np.float32))
            else:
                images.append(np.full((plan.region.height, plan.region.width), np.nan, dtype=np.float32))
                missing.append(f"{source} cannot be read again; its error image is not shown")
    return {"run_errors": np.stack(images), "run_errors_index": np.array(picks)}, missing


def _labels(grown, d):
    """The old descriptor's scene, algorithm, source and study facts on the grown one."""
    labelled = grown.labelled(scene=d.scene, algorithm=d.algorithm, source=d.source) if d.scene else grown
    return dataclasses.replace(labelled, study_facts=d.study_facts)


def _save(desc, target: Path, stem: str | None):
    desc.save(target, stem=stem)
    return desc
