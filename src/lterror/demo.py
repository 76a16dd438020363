"""``lterror demo``: a complete study in a few minutes, from nothing to a comparison.

The built-in study renders the ``caustic`` scene (a glass sphere under a small light) at 128x128
with Mitsuba 3's path tracer (``pt``) and LuxCore's primary-sample-space Metropolis light
transport (``pssmlt``: LuxCore ``path`` with the ``metropolis`` sampler), each calibrated to the
same time per run (equal-time comparison), the paper's own pairing; then analyses both algorithms
(:func:`lterror.analysis.analyze_study`), writes the HTML report and prints the comparison. The
path tracer's error is white (a flat ESE); PSSMLT's chains correlate neighbouring pixels (more
error power at low frequencies) and some runs get stuck (a wide upper band).

PSSMLT runs at a large-step rate of 0.5 with no burn-in. That rate is the one LuxCore's
Metropolis sampler uses during its built-in cooldown (a million samples or more, see
docs/luxcore.md), so the requested rate is the one in effect from the first sample; a lower rate
would need a burn-in of 3-10 s per run on one core, and as long again for its cooldown check
(more than the whole run budget here), and
short low-rate runs are biased (their mean is above the reference), so the two algorithms would
no longer converge to the same image and the equal-time MSE would not compare like with like.

``quick=True`` makes a tiny version (32x32, 8 runs, fixed 4 spp: the metropolis minimum) for
tests.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["DemoResult", "demo_study_text", "run_demo"]

DEFAULT_OUT = "lterror-demo"
#: runs per algorithm and seconds per run of the full demo (2 cores: about 1 minute in all,
#: renderer start-up, calibration and report included)
RUNS = 48
TARGET_SECONDS = 0.8


def demo_study_text(*, quick: bool = False) -> str:
    """The demo's study file (TOML)."""
    if quick:
        runs, res, budget = 8, (32, 32), "spp = 4"
    else:
        runs, res, budget = RUNS, (128, 128), f"target_seconds = {TARGET_SECONDS}"
    return f"""# lterror demo: path tracing vs PSSMLT on a caustic, equal time per run
name = "lterror demo{' (quick)' if quick else ''}"
seed = 2019
runs = {runs}
resolution = [{res[0]}, {res[1]}]

[[scene]]
name = "caustic"

[[algorithm]]
name = "pt"
renderer = "mitsuba"
integrator = "path"
sampler = "independent"
max_depth = 8
{budget}

# the rate LuxCore's sampler also uses during its cooldown: in effect from the first sample,
# so no burn-in is needed (docs/luxcore.md)
[[algorithm]]
name = "pssmlt"
renderer = "luxcore"
integrator = "path"
sampler = "metropolis"
large_step_rate = 0.5
burnin_samples = 0
max_depth = 8
{budget}
"""


@dataclass
class DemoResult:
    """Where the demo put everything, and what it found."""

    out: Path
    study_file: Path
    summary: Any
    descriptors: list = field(default_factory=list)
    report: Path | None = None
    seconds: float = 0.0


def run_demo(*, out: str | os.PathLike = DEFAULT_OUT, quick: bool = False, workers: int | None = None,
             progress: bool = True, report: bool = True) -> DemoResult:
    """Generate the demo study into ``out``, analyse it and (optionally) write its report.

    Re-running resumes (nothing is rendered twice). Returns a :class:`DemoResult`; raises
    :class:`lterror.errors.RenderError` if runs failed after all retries.
    """
    from lterror.analysis import analyze_study
    from lterror.errors import RenderError
    from lterror.io.atomic import atomic_write_text
    from lterror.runner import generate

    t0 = time.perf_counter()
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    study_file = out / "study.toml"
    text = demo_study_text(quick=quick)
    if not study_file.is_file() or study_file.read_text(encoding="utf-8") != text:
        atomic_write_text(study_file, text)
    summary = generate(study_file, out=out, workers=workers, progress=progress)
    if summary.failed:
        raise RenderError(summary.format())
    descriptors = analyze_study(out)
    report_path = None
    if report:
        from lterror.report.html import report as write_report

        report_path = Path(write_report(out))
    return DemoResult(out=out, study_file=study_file, summary=summary, descriptors=descriptors,
                      report=report_path, seconds=time.perf_counter() - t0)


def comparison_table(descriptors, *, targets=None):
    """Per scene, each algorithm's mse with its interval and tail index, best first, and below the
    table the verdicts of :func:`lterror.report.compare.compare` (simultaneous intervals, ties
    named) as sentences: a rich renderable. With ``targets`` (:func:`lterror.target.time_to_target`)
    the time to the target RMSE, its interval and the equal-quality time ratio are columns too."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    from lterror.report.compare import compare

    table = Table(title="equal-time comparison: error of one second of rendering (lower is better)")
    columns = ["scene", "algorithm", "N", "spp", "s/run", "MSE/s", "95% interval", "tail index"]
    if targets is not None:
        columns += ["T* to target (s)", "T* 95%", "time ratio"]
        targets = {(t.scene, t.name): t for t in targets}
    for col in columns:
        table.add_column(col, justify="left" if col in ("scene", "algorithm") else "right")
    verdicts = []
    by_scene: dict[str, list] = {}
    for d in descriptors:
        by_scene.setdefault(str(getattr(d, "scene", "") or ""), []).append(d)
    for scene, ds in sorted(by_scene.items()):
        rows = {r.name: r for r in compare(ds)}
        for d in sorted(ds, key=lambda d: rows[d.name].ratio):
            lo, hi = d.mse_ci95
            row = rows[d.name]
            tail = "-" if d.tail_index is None else f"{d.tail_index:.2g} ± {d.tail_index_se:.1g}"
            if d.heavy_tail:
                tail += " (heavy)"
            ratio = "" if row.is_best else f" ({row.ratio:.2g}x)"
            cells = [scene, str(getattr(d, "algorithm", None) or d.name), str(d.n), f"{d.mean_spp:.4g}",
                     f"{d.time_per_sample * d.mean_spp:.3g}", f"{d.mse:.4g}{ratio}", f"{lo:.4g} - {hi:.4g}", tail]
            if targets is not None:
                t = targets.get((d.scene, (d.rung or {}).get("ladder", d.name)))
                ci = "-" if t is None or t.seconds_ci95 is None else f"{t.seconds_ci95[0]:.3g} - {t.seconds_ci95[1]:.3g}"
                cells += (["-", "-", "-"] if t is None else
                          [f"{t.seconds:.3g}" + (" (ladder)" if t.method == "ladder" else ""), ci, f"{t.ratio:.3g}x"])
                if t is not None:
                    verdicts += [f"{scene + ': ' if scene else ''}{row.name}: {note}" for note in t.notes]
            table.add_row(*cells)
            verdicts.append(f"{scene + ': ' if scene else ''}{row.name}: {row.verdict}")
            if d.heavy_tail:
                verdicts.append(f"{scene + ': ' if scene else ''}{row.name}: heavy tail, its intervals are unreliable; "
                                "the 90-100 % band of the ESE is the honest summary")
    return Group(table, *(Text(v) for v in verdicts))
