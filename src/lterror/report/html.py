"""The HTML report: one self-contained page per study (or folder of descriptors).

``index.html`` holds every figure inline (PNG and SVG as data URIs), no scripts, no fonts or
styles from elsewhere, so it opens from ``file://`` without network access and can be mailed as one
file. The same figures are also written beside it (``figures/<scene>/``, SVG and PDF for papers,
PNG) and linked from the page; the report folder records what the report wrote, which is all it
ever removes or overwrites there (:mod:`lterror.report._output`).

Per scene and way of analysing it (descriptors that are not comparable, differing in error kind,
reference mode, channel or region, :meth:`lterror.descriptor.Descriptor.comparability`, are never in
one table): the equal-time comparison table (label values, the mse interval with the tail diagnosis
of the per-run MSEs, E(MSE) of the combined render, bias² with its interval or, without a
reference, the corrected mse the ranking uses, the ratio to the best and the verdict,
:mod:`lterror.report.compare`), a note for each algorithm whose runs used a quasi-Monte Carlo or
Metropolis sampler or a biased integrator, for which "per second" does not hold (METHOD.md section
4; from the facts the descriptors record), the ESE plot and the ESE means with their intervals, SDpp side by side, the
covariance images, the mean image, MSE versus N and the best, median and worst runs. Then the
study's settings as its descriptors record them (:func:`lterror.analysis.study.study_facts`): the
report reads descriptors only, never runs or a manifest. Every name shown is HTML-escaped.

The markup is in jinja2 templates (``templates/``: ``page.html``, ``section.html``, ``macros.html``
and ``report.css``, shipped as package data) with autoescape on; this module builds their context
from the descriptors as plain data and never passes markup into them.
"""

from __future__ import annotations

import base64
import functools
import html
import json
import math
import os
import platform
import socket
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import jinja2
import numpy as np
from markupsafe import Markup

from lterror.errors import InputError, LterrorError, StudyError, warn
from lterror.io.atomic import atomic_write_text
from lterror.studydir import StudyDir
from lterror.naming import slugify
from lterror.report.convergence import convergence_context, convergence_figures
from lterror.report import images as _images
from lterror.report import maps as _maps
from lterror.report._descriptors import load_for_figures
from lterror.report._output import ReportFolder
from lterror.report._style import FigureSaver, palette
from lterror.report.compare import PER_SECOND_CAVEAT, Row, agreement_notes, compare
from lterror.report.mse_vs_n import descriptor_curves, mse_vs_n_figure
from lterror.report.plots import ese_figure, region_size


def esc(value) -> str:
    """HTML-escape anything shown on the page (names are free-form labels)."""
    return html.escape(str(value), quote=True)


@dataclass
class _Section:
    """The descriptors of one table: one scene, and everything that must agree for their numbers
    to be compared (:meth:`lterror.descriptor.Descriptor.comparability`: error kind, reference mode,
    channel, region) plus the region's size."""

    scene: str
    channel: str
    size: tuple[int, int]
    descriptors: list = field(default_factory=list)
    error: str = "absolute"
    reference: str = "a reference image"
    region_mode: str | None = None

    @property
    def title(self) -> str:
        extra = [] if self.channel == "Y" else [f"channel {self.channel}"]
        return self.scene + (f" ({', '.join(extra)})" if extra else "")

    @property
    def refless(self) -> bool:
        return self.reference == "mean of the runs"


def _comparable_key(d) -> tuple:
    """What a table's descriptors share: their :meth:`comparability` and the region's size (which a
    descriptor without a region dict takes from its images)."""
    c = d.comparability()
    return (c["error"], c["reference"], c["channel"], tuple(c["region"]), region_size(d))


# -- finding the descriptors ----------------------------------------------------------------------

def _descriptor_files(folder: Path, skip: Path) -> tuple[list[Path], list[Path]]:
    """(NAME.json with NAME.npz beside, lterror descriptor JSONs whose NPZ is missing) anywhere below
    ``folder`` (descriptors live in ``<scene>/<algorithm>.json``), hidden files and folders and the
    report folder ``skip`` left out. Other JSON files (a ``truth.json``) are not descriptors."""
    skip = skip.resolve()
    complete, incomplete = [], []
    for root, dirs, names in os.walk(folder):
        dirs[:] = sorted(d for d in dirs if not d.startswith(".") and (Path(root) / d).resolve() != skip)
        for name in sorted(names):
            p = Path(root) / name
            if name.startswith(".") or p.suffix != ".json":
                continue
            if p.with_suffix(".npz").is_file():
                complete.append(p)
            elif _is_descriptor_json(p):
                incomplete.append(p)
    return complete, incomplete


def _is_descriptor_json(path: Path) -> bool:
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(meta, dict) and "format_version" in meta


@dataclass
class _LeftOut:
    path: Path
    why: str


def _load_all(source: Path, out: Path) -> tuple[list, list[_LeftOut]]:
    """(descriptors, descriptors left out) for a study dir or a folder of descriptors; every one
    left out is also warned about."""
    if not source.is_dir():
        raise InputError(f"{source}: not a folder; give a study directory (with manifest.sqlite) or a "
                         "folder of descriptors (NAME.json + NAME.npz)")
    study = StudyDir(source)
    folder = study.descriptors if study.descriptors.is_dir() else source
    files, incomplete = _descriptor_files(folder, skip=out)
    left_out = [_LeftOut(p, f"its NPZ ({p.with_suffix('.npz').name}) is missing; re-run `lterror analyze` to "
                            "write it again") for p in incomplete]
    loaded = []
    for p in files:
        loaded.append((p, load_for_figures(p)))
    kept, dropped = _newest_per_algorithm(loaded)
    left_out += dropped
    for lo in left_out:
        warn(f"{lo.path}: descriptor left out of the report: {lo.why}")
    if not kept:
        if study.manifest_path.is_file():
            raise StudyError(f"{folder}: no descriptors in this study yet; run `lterror analyze {source}` "
                             "first, then the report")
        raise InputError(f"{folder}: no descriptors (NAME.json beside NAME.npz) found; write them with "
                         "`lterror analyze RUNS --out DIR`")
    return kept, left_out


def _newest_per_algorithm(loaded: list[tuple[Path, object]]) -> tuple[list, list[_LeftOut]]:
    """One descriptor per (scene, algorithm, channel, region, error kind, reference mode): two would
    share a table row
    (e.g. ``<scene>--<algorithm>.json`` of an earlier lterror beside ``<scene>/<algorithm>.json``).
    The newest JSON is kept; each other one is left out, naming the one kept."""
    by_key: dict[tuple, list[tuple[Path, object]]] = {}
    for p, d in loaded:
        key = (getattr(d, "scene", None) or "", d.name, *_comparable_key(d))
        by_key.setdefault(key, []).append((p, d))
    kept, dropped = [], []
    for group in by_key.values():
        group.sort(key=lambda pd: pd[0].stat().st_mtime_ns, reverse=True)
        kept.append(group[0][1])
        dropped += [_LeftOut(p, f"the same scene, algorithm and channel, analysed the same way, as {group[0][0]}, which is newer")
                    for p, _ in group[1:]]
    return kept, dropped


def _study_order(d) -> float:
    """A descriptor's position in its study (recorded by the study's analysis; inf: none)."""
    order = (getattr(d, "study_facts", None) or {}).get("order")
    return float(order) if isinstance(order, (int, float)) and not isinstance(order, bool) else math.inf


def _sections(descriptors: Sequence) -> list[_Section]:
    """Sections in the study's order of (scene, algorithm), as its descriptors record it; scenes
    and algorithms without one follow, by name."""
    scenes_rank: dict[str, float] = {}
    for d in descriptors:
        scene = getattr(d, "scene", None) or ""
        scenes_rank[scene] = min(scenes_rank.get(scene, math.inf), _study_order(d))

    def key(d):
        scene = getattr(d, "scene", None) or ""
        return (scenes_rank[scene], scene, _study_order(d), d.name)

    sections: dict[tuple, _Section] = {}
    for d in sorted(descriptors, key=key):
        scene = getattr(d, "scene", None) or "all descriptors"
        error, reference, channel, region, size = _comparable_key(d)
        sections.setdefault((scene, *_comparable_key(d)), _Section(
            scene, channel, size, error=error, reference=reference, region_mode=region[0])).descriptors.append(d)
    # one scene analysed in two ways (region sizes, error kinds, ...) gives two sections, never one
    # table: their titles say what differs
    by_scene: dict[tuple, list[_Section]] = {}
    for s in sections.values():
        by_scene.setdefault((s.scene, s.channel), []).append(s)
    for group in by_scene.values():
        if len(group) < 2:
            continue
        varies = {what: len({get(s) for s in group}) > 1 for what, get in (
            ("size", lambda s: s.size), ("mode", lambda s: s.region_mode), ("error", lambda s: s.error),
            ("reference", lambda s: s.reference))}
        for s in group:
            extra = []
            if varies["size"] or varies["mode"]:
                mode = f"{s.region_mode} " if varies["mode"] and s.region_mode else ""
                extra.append(f"{mode}{s.size[1]}x{s.size[0]} region")
            if varies["error"]:
                extra.append(f"{s.error} error")
            if varies["reference"]:
                extra.append("reference-less" if s.refless else "against a reference")
            s.scene = ", ".join([s.scene, *extra])
    return list(sections.values())


# -- where "per second" does not hold (METHOD.md section 4) --------------------------------------

def per_second_reasons(facts: Iterable[Mapping[str, Any]]) -> list[str]:
    """Why the per-second normalisation does not hold for an algorithm whose runs have these facts.

    Parameters
    ----------
    facts : iterable of mappings
        The facts of its runs as the backends describe them (:meth:`RenderBackend.facts`:
        ``integrator``, ``sampler``, ``sampler_kind``, ``consistent_biased``); never renderer or
        sampler names.

    Returns
    -------
    list of str
        One clause per reason (empty: independent Monte Carlo, or nothing known, per second holds).
    """
    facts = list(facts)

    def names(pick, key):
        return sorted({str(f.get(key) or "unnamed") for f in facts if pick(f)})

    reasons = []
    for smp in names(lambda f: f.get("sampler_kind") == "qmc", "sampler"):
        reasons.append(f"its runs use the {smp} sampler (stratified or quasi-Monte Carlo samples), whose "
                       "error does not fall as 1/time (usually faster)")
    for smp in names(lambda f: f.get("sampler_kind") == "markov_chain", "sampler"):
        reasons.append(f"its runs use the {smp} sampler (a Markov chain): every run holds the chain's "
                       "start-up phase, whose error does not fall as 1/time")
    for integ in names(lambda f: f.get("consistent_biased") is True, "integrator"):
        reasons.append(f"the {integ} integrator is biased (consistent): its bias does not shrink as 1/time "
                       "(METHOD.md section 4: compare its ESE at budget T and 16T)")
    return reasons


def per_second_notes(descriptors: Sequence) -> dict[str, str]:
    """The report's note, per descriptor name, for algorithms where "per second" does not hold:
    from the facts its descriptor records (:func:`lterror.analysis.study.study_facts`)."""
    notes = {}
    for d in descriptors:
        got = list((getattr(d, "study_facts", None) or {}).get("facts") or [])
        reasons = per_second_reasons(got) if got else []
        if reasons:
            spp = float(d.mean_spp)
            notes[d.name] = (
                f"Per second does not hold for {d.name}: {'; '.join(reasons)}. Its mse per second, its ratio "
                f"and its verdict describe its runs' own budget ({spp:.3g} spp, "
                f"{spp * float(d.time_per_sample):.3g} s per run) only, not what it reaches in other times.")
    return notes


# -- study settings -------------------------------------------------------------------------------

def _range(values) -> str:
    vals = [v for v in values if v is not None]
    if not vals:
        return "not recorded"
    lo, hi = min(vals), max(vals)
    fmt = (lambda v: f"{v:.3g}") if isinstance(lo, float) else str
    return fmt(lo) if lo == hi else f"{fmt(lo)}-{fmt(hi)}"


def _renderer_text(name, version) -> str:
    name, version = (name or "").strip(), (version or "").strip()
    if version.lower().startswith(name.lower()):  # "mitsuba" + "mitsuba 3.9.1 (llvm_ad_rgb)"
        return version or "not recorded"
    return f"{name} {version}".strip() or "not recorded"


def _settings_rows(descriptors: Sequence) -> list[list[str]]:
    """Per (scene, algorithm), in the study's order: renderer and version, runs, spp, seconds,
    seeds, host, threads, as each descriptor records them."""
    rows = []
    for d in sorted(descriptors, key=lambda d: (_study_order(d), getattr(d, "scene", None) or "", d.name)):
        runs = d.runs or []
        facts = getattr(d, "study_facts", None) or {}
        renderer = ", ".join(_renderer_text(name, version) for name, version in
                             zip(facts.get("renderers") or [], facts.get("renderer_versions") or []))
        failed = int(facts.get("runs_failed") or 0)
        rows.append([getattr(d, "scene", None) or "", d.name, renderer or "not recorded",
                     f"{d.n} analysed" + (f", {failed} failed" if failed else ""),
                     _range([float(r["spp"]) for r in runs]), _range([float(r["seconds"]) for r in runs]),
                     _range([r.get("seed") for r in runs]), ", ".join(map(str, facts.get("hosts") or []))
                     or "not recorded", _range(facts.get("threads") or [])])
    return rows


# -- templates ------------------------------------------------------------------------------------
#
# The page's markup is in templates/ (package data): page.html, section.html, macros.html and
# report.css. What follows builds their context: plain data (strings, numbers formatted as shown,
# lists, dicts; figures as data: URIs), never markup. Every value a template prints is escaped.


def _finalize(value: Any) -> Markup:
    """Escape every value a template prints as :func:`esc` does (``html.escape``, quotes too), so the
    page's escaping is the one it always had; output of the templates' own macros is already markup.
    Autoescape stays on as well: a value this let through unescaped would be escaped by it."""
    return value if isinstance(value, Markup) else Markup(esc(value))


@functools.cache
def _env() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.PackageLoader("lterror", "report/templates"),
                              autoescape=jinja2.select_autoescape(["html"], default=True),
                              finalize=_finalize, trim_blocks=True, lstrip_blocks=True,
                              undefined=jinja2.StrictUndefined)


def _macros():
    return _env().get_template("macros.html").module


def _data_uri(path: Path) -> str:
    mime = {".png": "image/png", ".svg": "image/svg+xml"}[path.suffix]
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


def _display_width(path: Path) -> int | None:
    """``width`` attribute: PNGs at half their pixels (200 dpi figures shown at 100 px per inch,
    sharp on high-density screens); SVGs are sized by the style sheet (None)."""
    if path.suffix != ".png":
        return None
    head = path.read_bytes()[:24]
    return int.from_bytes(head[16:20], "big") // 2 if head[12:16] == b"IHDR" else None


def _figure_context(path: Path, out: Path, alt: str, extra: Sequence[Path] = ()) -> dict[str, Any]:
    """A figure's context: alt text and links to its files beside the page; the image inline (its
    data: URI, base64 only, no user text) and its display width come from the file once it is
    written (:func:`_inline`). The caption is the template's."""
    return {"src": None, "width": None, "alt": alt, "path": path,
            "links": [{"href": p.relative_to(out).as_posix(), "label": p.suffix[1:].upper()}
                      for p in (path, *extra)]}


def _inline(figures: Sequence[dict[str, Any]]) -> None:
    """Fill in the image of each figure context of :func:`_figure_context`, from its written file."""
    for fig in figures:
        path = fig.pop("path")
        fig["src"], fig["width"] = _data_uri(path), _display_width(path)


def _fmt(x) -> str | None:
    """A number as the page shows it (three significant digits); None for a missing or non-finite
    one, which the templates show as a dash."""
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return None
    return f"{x:.3g}"


def _ci(ci) -> list[str | None] | None:
    return None if ci is None else [_fmt(ci[0]), _fmt(ci[1])]


def _level(rows: list[Row]) -> str:
    """The ratio intervals' joint coverage, e.g. ``95 %`` (simultaneous over all pairs)."""
    return f"{rows[0].ratio_confidence * 100:.3g} %"


#: below this many runs the report says that the intervals are approximate (their measured coverage
#: at small N is in docs/statistics.md)
FEW_RUNS = 20
HEAVY_TAIL_TEXT = "heavy tail: intervals unreliable, the 90\u2013100 % band of the ESE is the honest summary"


def _plus_minus(value: float, se: float) -> str:
    """``1.6 ± 0.6``: two significant digits, the error rounded to the same decimal place."""
    if not np.isfinite(value):
        return "\u221e"
    decimals = max(0, 1 - int(np.floor(np.log10(abs(value))))) if value != 0 else 1
    text = f"{value:.{decimals}f}"
    return text if se is None or not np.isfinite(se) else f"{text} \u00b1 {se:.{decimals}f}"


def tail_diagnosis(d) -> list[tuple[str, str]]:
    """What the report says beside an algorithm's mse interval: ``(css class, text)`` items, the
    tail index of its per-run MSEs (Hill), and warnings for a heavy tail and for few runs."""
    n = int(d.n)
    alpha, se, k = d.tail_index, d.tail_index_se, d.tail_k
    if alpha is not None and np.isfinite(float(alpha)):
        out = [("tail", f"tail index \u03b1 = {_plus_minus(float(alpha), None if se is None else float(se))}"
                        + (f" (Hill, on the {k} largest of {n})" if k else ""))]
    elif k is not None:  # an estimate was made: alpha is infinite (the largest m_n are all equal)
        out = [("tail", f"tail index \u03b1 = \u221e (Hill, on the {k} largest of {n}: no tail)")]
    elif n < 6:
        out = [("tail", "tail index not estimated (fewer than 6 runs)")]
    else:
        out = [("tail", "tail index not in this descriptor (written by an earlier lterror; re-run "
                        "`lterror analyze`)")]
    if d.heavy_tail:
        out.append(("warn heavy-tail", HEAVY_TAIL_TEXT))
    if n < FEW_RUNS:
        out.append(("warn few-runs", f"few runs (N = {n}): intervals are approximate"))
    return out




def bias_text(d) -> str | None:
    """``bias not significant`` / ``bias significant`` (with a reference and at least 3 runs)."""
    if d.bias_significant is None:
        return None
    return "bias significant" if d.bias_significant else "bias not significant"


def _noise_subtracted(d) -> bool:
    """With a reference rendered by lterror: its own noise is known and subtracted in
    ``mse_corrected`` and ``bias2_corrected`` (and ``bias2_ci95``)."""
    return bool(getattr(d, "reference_noise_known", None)) and getattr(d, "bias2_corrected", None) is not None



def _dropped(d) -> int:
    return len(d.dropped_runs or [])



def _diagnosis(items: Sequence[tuple[str, str]]) -> list[dict[str, Any]]:
    return [{"cls": cls, "text": text, "warn": cls.startswith("warn")} for cls, text in items]


def _bias_context(d) -> dict[str, Any] | None:
    if d.bias2 is None:
        return None
    # bias2_ci95 is about bias2_corrected where the reference's noise was subtracted
    value = d.bias2_corrected if _noise_subtracted(d) else d.bias2
    return {"value": _fmt(value), "noise": _noise_subtracted(d), "ci": _ci(d.bias2_ci95), "text": bias_text(d),
            "why": "fewer than 3 runs" if int(d.n) < 3 else "written by an earlier lterror"}


def _mse_context(d, refless: bool) -> dict[str, Any]:
    """mse per second with its interval, how it was made where that is not the bootstrap-t, the
    mse with the reference's own noise subtracted where it is known, and the tail diagnosis."""
    method = getattr(d, "interval_method", "bootstrap-t")
    how = {"bootstrap-t": "", "student-t": "Student t interval (fewer than 4 runs)",
           "BCa": "BCa interval (written by an earlier lterror)"}.get(method, f"{method} interval")
    corrected = None
    if not refless and _noise_subtracted(d) and d.mse_corrected is not None:
        corrected = {"value": _fmt(float(d.mse_corrected)), "ci": _ci(d.mse_corrected_ci95)}
    return {"mse": _fmt(float(d.mse)), "ci": _ci(d.mse_ci95), "how": how, "corrected": corrected,
            "diagnosis": _diagnosis(tail_diagnosis(d))}


def _corrected_context(d) -> dict[str, Any] | None:
    if d.mse_corrected is None:
        return None
    return {"value": _fmt(float(d.mse_corrected)), "ci": _ci(d.mse_corrected_ci95),
            "factor": f"{float(d.refless_factor):.4g}"}


def _table_context(rows: list[Row], descriptors: Sequence, colors: dict, caveats: dict | None = None, *,
                   refless: bool = False) -> dict[str, Any]:
    """The comparison table's data: one dict per row of :func:`compare`, in its order."""
    by_name = {d.name: d for d in descriptors}
    out = []
    for r in rows:
        d = by_name[r.name]
        total = float(d.mean_spp) * r.n
        out.append({
            "name": r.name, "label": r.label, "n": r.n, "dropped": _dropped(d), "color": colors.get(r.name, "#888"),
            "best": r.is_best, "worse": (not r.is_best) and bool(r.significant), "caveat": r.name in (caveats or {}),
            # the descriptor's own mse and interval (Row.mse of the best is what it is ranked by)
            "mse": _mse_context(d, refless),
            "rmse": _fmt(float(d.rmse)), "rmse_std": _fmt(float(d.rmse_std)),
            "spp": _fmt(float(d.mean_spp)), "time_per_sample": _fmt(float(d.time_per_sample)),
            "combined": {"value": _fmt(r.expected_mse_combined),
                         "spp": f"{total:.0f}" if total >= 1 and abs(total - round(total)) < 1e-6 else f"{total:.3g}",
                         "seconds": _fmt(float(d.time_per_sample) * total)},
            "corrected": _corrected_context(d) if refless else None,
            "bias": None if refless else _bias_context(d),
            "ratio": _fmt(r.ratio), "ratio_ci": _ci(r.ratio_ci95), "verdict": r.verdict})
    return {"refless": refless, "level": _level(rows), "rows": out}


def _table(rows: list[Row], descriptors: Sequence, colors: dict, caveats: dict | None = None, *,
           refless: bool = False) -> str:
    """The comparison table's HTML (the ``table`` macro of templates/macros.html)."""
    return str(_macros().table(_table_context(rows, descriptors, colors, caveats, refless=refless)))


def _table_notes_context(ds: Sequence, refless: bool) -> list[dict[str, Any]]:
    """The notes below a section's table, as data: what the tail index, the bias interval and the
    corrected mse are, and runs dropped for non-finite pixels (their texts are in macros.html)."""
    heavy = [d.name for d in ds if d.heavy_tail]
    few = sorted({int(d.n) for d in ds if int(d.n) < FEW_RUNS})
    notes = [{"kind": "tail", "warning": bool(heavy or few), "heavy": ", ".join(heavy),
              "few": ", ".join(map(str, few)), "few_runs": FEW_RUNS}]
    if refless:
        notes.append({"kind": "refless"})
    else:
        if any(_noise_subtracted(d) for d in ds):
            notes.append({"kind": "noise known"})
        unknown = [d.name for d in ds if getattr(d, "reference_noise_known", None) is False]
        if unknown:
            notes.append({"kind": "noise unknown", "names": ", ".join(unknown)})
    if not refless and any(d.bias2 is not None for d in ds):
        notes.append({"kind": "bias"})
    for d in ds:
        if d.drop_nonfinite_runs or d.dropped_runs:
            k = _dropped(d)
            what = (f"{k} run{'s' if k != 1 else ''} with non-finite pixels {'were' if k != 1 else 'was'} dropped"
                    if k else "no run had non-finite pixels")
            notes.append({"kind": "dropped", "name": d.name, "what": what,
                          "runs": [str(r.get("path", r) if isinstance(r, dict) else r) for r in (d.dropped_runs or [])]})
    return notes


def _table_notes(ds: Sequence, refless: bool) -> list[str]:
    """The notes below a section's table, each as HTML (the ``table_note`` macro)."""
    macro = _macros().table_note
    return [str(macro(n)) for n in _table_notes_context(ds, refless)]


def _section_figures(sec: _Section, idx: int) -> dict[str, tuple[str, tuple[str, ...]]]:
    """Each figure of a section: key -> (base path relative to the report folder, formats). The one
    place that names the report's figure files (also what the report folder is checked against)."""
    folder = f"figures/{idx:02d}-{slugify(sec.scene)}" + ("" if sec.channel == "Y" else f"/{sec.channel}")
    figs = {"ese": (f"{folder}/ese", (".svg", ".pdf", ".png")), "ese-mean": (f"{folder}/ese-mean", (".svg", ".png")),
            "sdpp": (f"{folder}/sdpp", (".png", ".pdf")),
            "covariance": (f"{folder}/covariance", (".png", ".pdf")), "mean": (f"{folder}/mean", (".png",))}
    for i, d in enumerate(sec.descriptors):
        figs[f"mse-vs-n-{i}"] = (f"{folder}/mse-vs-n-{i:02d}-{slugify(d.name)}", (".png", ".svg"))
        figs[f"runs-{i}"] = (f"{folder}/runs-{i:02d}-{slugify(d.name)}", (".png",))
    figs.update(_maps.section_figures(folder, sec.descriptors))  # where in the image (issue 15)
    figs.update(convergence_figures(sec.descriptors, folder))
    return figs


def _planned_files(sections: Sequence[_Section]) -> list[str]:
    return ["index.html"] + [base + sfx for i, sec in enumerate(sections)
                             for base, suffixes in _section_figures(sec, i).values() for sfx in suffixes]


def _section_context(sec: _Section, folder: ReportFolder, colors: dict, idx: int, saver: FigureSaver,
                     shown: list[dict[str, Any]]) -> dict[str, Any]:
    """One section's data for section.html; has ``saver`` write its figures (and records them in
    the folder), and adds the context of each figure the page shows to ``shown``, whose images
    :func:`_inline` fills in once the figures are written."""
    ds = sec.descriptors
    out = folder.path
    figures = _section_figures(sec, idx)

    def save(fig, key: str) -> list[Path]:
        base, suffixes = figures[key]
        paths = saver.save(fig, out / base, suffixes)
        folder.wrote(paths)
        return paths

    def _figure(path: Path, out: Path, alt: str, extra: Sequence[Path] = ()) -> dict[str, Any]:
        shown.append(_figure_context(path, out, alt, extra))
        return shown[-1]

    refs = sorted({"mean of the runs (reference-less)" if str(d.reference) == "mean" else Path(d.reference).name
                   for d in ds})
    rows = compare(ds)
    caveats = per_second_notes(ds)
    ctx: dict[str, Any] = {
        "index": idx, "title": sec.title, "width": sec.size[1], "height": sec.size[0],
        "references": ", ".join(refs), "errors": " and ".join(sorted({d.error for d in ds})),
        "ns": ", ".join(sorted({str(d.n) for d in ds})),
        "table": _table_context(rows, ds, colors, caveats, refless=sec.refless),
        "caveats": list(caveats.values()), "agreement": list(agreement_notes(ds)),
        "notes": _table_notes_context(ds, sec.refless)}

    svg, pdf, png = save(ese_figure(ds, colors=colors), "ese")
    ctx["ese"] = _figure(svg, out, f"ESE plot of {sec.title}", (pdf, png))
    # the interval of each mean curve in a figure of its own: drawn over the percentile bands it
    # would be a fourth shade of the same colour, as wide as the head band for heavy-tailed runs
    without = [d.name for d in ds if getattr(d, "ese_mean_ci95", None) is None]
    ctx["without_ci"], ctx["without_ci_count"], ctx["ese_mean"] = ", ".join(without), len(without), None
    if without:
        warn(f"{sec.title}: the interval of the ESE mean is not shown for {', '.join(without)} (its descriptor "
             "has no ese_mean_ci95; re-run `lterror analyze`)")
    else:
        svg, png = save(ese_figure(ds, colors=colors, ci=True, bands=False), "ese-mean")
        ctx["ese_mean"] = _figure(svg, out, f"ESE mean with its interval of {sec.title}", (png,))

    sd = save(_images.sdpp_figure(ds), "sdpp")
    ctx["sdpp"] = _figure(sd[0], out, f"SDpp of {sec.title}", sd[1:])
    cov = save(_images.covariance_figure(ds), "covariance")
    ctx["covariance"] = _figure(cov[0], out, f"covariance images of {sec.title}", cov[1:])
    mean = save(_images.mean_image_figure(ds), "mean")
    ctx["mean"] = _figure(mean[0], out, f"mean images of {sec.title}")

    ctx["mse_vs_n"] = []
    for i, d in enumerate(ds):
        try:
            curves = descriptor_curves(d, proxy_only=True)
            paths = save(mse_vs_n_figure(curves), f"mse-vs-n-{i}")
        except (LterrorError, OSError) as exc:
            ctx["mse_vs_n"].append({"not_shown": _not_shown(sec, d, "MSE versus N", exc)})
            continue
        ctx["mse_vs_n"].append({"not_shown": None, "name": d.name, "truth": curves.naive is not None,
                                "band": curves.line_band is not None,
                                "figure": _figure(paths[0], out, f"MSE versus N of {d.name}", paths[1:])})

    ctx["runs"] = []
    for i, d in enumerate(ds):
        try:
            paths = save(_images.outlier_figure(d), f"runs-{i}")
        except (LterrorError, OSError) as exc:
            ctx["runs"].append({"not_shown": _not_shown(sec, d, "single runs", exc)})
            continue
        ctx["runs"].append({"not_shown": None, "name": d.name,
                            "figure": _figure(paths[0], out, f"error images of single runs of {d.name}")})
    ctx["maps"] = _maps.section_context(ds, rows, save, lambda p, alt, extra=(): _figure(p, out, alt, extra))
    ctx["convergence"] = convergence_context(ds, save, lambda p, alt, extra: _figure(p, out, alt, extra))
    return ctx


def _not_shown(sec: _Section, d, what: str, exc: Exception) -> dict[str, str]:
    """A figure that needs the run files (gone, or unreadable): said on the page and warned about."""
    warn(f"{sec.title}, {d.name}: {what} not shown in the report ({exc})")
    return {"name": d.name, "what": what, "why": str(exc)}


def _settings_context(descriptors: Sequence) -> dict[str, Any]:
    """The settings section: the rows and, for descriptors of a study, the study's times and file."""
    study = next((f["study"] for d in descriptors if (f := getattr(d, "study_facts", None) or {}).get("study")),
                 {})
    return {"rows": [[str(c) for c in r] for r in _settings_rows(descriptors)],
            "from_study": bool(study), "created": study.get("created"), "updated": study.get("updated"),
            "study_text": study.get("text")}


def report(source: str | os.PathLike, *, out: str | os.PathLike | None = None,
           title: str | None = None, force: bool = False, workers: int | None = None) -> Path:
    """Write the HTML report of a study directory or a folder of descriptors.

    Parameters
    ----------
    source : path-like
        A study directory (``manifest.sqlite`` and ``descriptors/``, as written by ``lterror
        generate`` and ``lterror analyze DIR``) or a folder of descriptors (``NAME.json`` +
        ``NAME.npz``, in subfolders too).
    out : path-like, optional
        Report folder; default ``SOURCE/report``. Gets ``index.html``, ``figures/`` and the record
        of what the report wrote there (see :mod:`lterror.report._output`).
    title : str, optional
        Page title; default: the source folder's name.
    force : bool, optional
        Write into a folder that holds files lterror did not write: files at the report's own
        names are overwritten, nothing else is touched and nothing of the user's is deleted.
    workers : int, optional
        Processes that draw and save the figures at once (:class:`~lterror.report._style.FigureSaver`);
        default: one per core; 1 saves them all in this process.

    Returns
    -------
    pathlib.Path
        ``OUT/index.html``.

    Raises
    ------
    InputError, StudyError
        No descriptors found, unreadable ones, or an ``out`` the report may not write into.
    """
    src = Path(source)
    out_dir = Path(out) if out is not None else StudyDir(src).report
    shown: list[dict[str, Any]] = []
    # the workers start first: they import the figure modules while the descriptors load
    with FigureSaver(workers) as saver:
        descriptors, left_out = _load_all(src, out_dir)
        sections = _sections(descriptors)
        colors = palette([d.name for s in sections for d in s.descriptors])
        study_settings = _settings_context(descriptors)
        folder = ReportFolder(out_dir, _planned_files(sections), force=force,
                              default=out_dir.resolve() == StudyDir(src).report.resolve())
        section_contexts = [_section_context(sec, folder, colors, i, saver, shown) for i, sec in enumerate(sections)]
        saver.finish()
    _inline(shown)
    page_title = title or f"lterror report: {src.resolve().name}"
    context = {
        "title": page_title, "written": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "version": _version(), "host": socket.gethostname(), "platform": platform.platform(),
        "source": str(src.resolve()), "per_second_caveat": PER_SECOND_CAVEAT,
        "left_out": [{"path": str(lo.path), "why": lo.why} for lo in left_out],
        "nav": [{"title": s.title, "count": len(s.descriptors)} for s in sections],
        "sections": section_contexts,
        "study_settings": study_settings}
    page = _env().get_template("page.html").render(context)
    index = out_dir / "index.html"
    atomic_write_text(index, page)
    folder.wrote([index])
    folder.finish()
    return index


def _version() -> str:
    try:
        from lterror import __version__

        return __version__
    except ImportError:  # pragma: no cover
        return "?"
