"""``reproduce``: run the experiments, check their findings, write the summary page and JSON."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Iterable

from lterror.errors import InputError, RenderError
from lterror.reproduce.checks import FAIL, Finding, not_checked
from lterror.reproduce.experiments import EXPERIMENTS, MODES, Mode

DEFAULT_OUT = "lterror-reproduce"


@dataclasses.dataclass
class Outcome:
    """What :func:`reproduce` found and where it put it."""

    out: Path
    mode: str
    findings: list[Finding]
    seconds: dict[str, float]
    index: Path
    json: Path
    rendered: int = 0  #: runs rendered by this call (0 when every study was complete already)

    @property
    def failed(self) -> list[Finding]:
        return [f for f in self.findings if f.verdict == FAIL]


class _Context:
    """What an experiment uses: its studies (generated or resumed, analysed, reported), subsets of
    an ensemble, figures, and ensembles kept for a later experiment."""

    def __init__(self, out: Path, mode: Mode, *, workers: int | None, progress: bool, client=None):
        self.out, self.mode, self.workers, self.progress, self.client = out, mode, workers, progress, client
        self.links: dict[str, list[tuple[str, str]]] = {}
        self.experiment = ""
        self._kept: dict[str, dict] = {}
        self.rendered = 0

    def study(self, folder: str, text: str, **analysis) -> dict[str, Any]:
        """Generate (or resume) the study ``text`` in ``OUT/folder``, analyse (with the options
        ``analysis`` of :func:`lterror.analysis.analyze`) and report it; its descriptors by
        algorithm name (a ladder's rungs by their labels)."""
        from lterror.analysis import analyze_study
        from lterror.io.atomic import atomic_write_text
        from lterror.report.html import report
        from lterror.runner import generate
        from lterror.studydir import StudyDir

        root = self.out / folder
        root.mkdir(parents=True, exist_ok=True)
        toml = root / "study.toml"
        if not toml.is_file() or toml.read_text(encoding="utf-8") != text:
            atomic_write_text(toml, text)
        options = {} if self.client is None else {"client": self.client}
        summary = generate(toml, out=root, workers=self.workers, progress=self.progress, **options)
        if summary.failed:
            raise RenderError(f"{root}: {summary.format()}")
        rendered = summary.rendered + sum(int(r.get("rendered", 0)) for r in summary.references)
        self.rendered += rendered
        # a study that rendered nothing now and whose analysis recorded these very runs is not
        # analysed and reported again: the check reads the same descriptors
        stamp = root / ".lterror-reproduce.json"
        state = {"lterror": _version(), "study": text, "done": summary.done + summary.rendered, "analysis": analysis}
        descriptors = _analysed(root, stamp, state) if rendered == 0 else None
        index = StudyDir(root).report / "index.html"
        if descriptors is None or not index.is_file():
            descriptors = analyze_study(root, **analysis)
            index = report(root)
            atomic_write_text(stamp, json.dumps(state))
        self.links.setdefault(self.experiment, []).append((folder, index.relative_to(self.out).as_posix()))
        return {d.algorithm or d.name: d for d in descriptors}

    def subset(self, desc, n: int):
        """The descriptor of the first ``n`` runs of ``desc`` (same reference and options)."""
        import lterror
        from lterror.io.runsets import Run

        root = Path(desc.source) if desc.source else Path.cwd()
        runs = [Run(root / r["path"], float(r["spp"]), float(r["seconds"]), r.get("seed")) for r in desc.runs[:n]]
        reference = None if str(desc.reference) == "mean" else desc.reference
        return lterror.analyze(runs, reference=reference, name=f"{desc.name} (first {n})",
                               relative=desc.error == "relative")

    def figure(self, experiment: str, name: str, curves) -> None:
        """An MSE-versus-N figure of an experiment, linked from the summary page."""
        from lterror.report.mse_vs_n import plot_mse_vs_n

        path = plot_mse_vs_n(curves, out=self.out / experiment / f"{name}.png")
        self.links.setdefault(experiment, []).append((f"{name} (figure)", path.relative_to(self.out).as_posix()))

    def soft(self, finding: Finding) -> Finding:
        """A finding that is held to its threshold only at the default and full sizes: in quick mode
        (N = 12 at 64x64) it is a measured row, since its threshold is not robust at that size."""
        if self.mode.name != "quick" or finding.verdict not in ("pass", "fail"):
            return finding
        note = "; ".join(x for x in (finding.note, f"not held to its threshold at {self.mode.name} size") if x)
        return dataclasses.replace(finding, verdict="measured", note=note)

    def keep(self, key: str, descriptors: dict) -> None:
        self._kept[key] = descriptors

    def kept(self, key: str) -> dict | None:
        return self._kept.get(key)


def _version() -> str:
    from lterror import __version__

    return __version__


def _analysed(root: Path, stamp: Path, state: dict) -> list | None:
    """The study's descriptors if its last analysis (``stamp``) was of this state, else None."""
    from lterror.descriptor import load
    from lterror.errors import LterrorError
    from lterror.manifest import Manifest
    from lterror.naming import pair_path
    from lterror.studydir import StudyDir

    try:
        if json.loads(stamp.read_text(encoding="utf-8")) != state:
            return None
        study = StudyDir(root)
        with Manifest(study.manifest_path) as m:
            pairs = [(r["scene"], r["algorithm"]) for r in _done_pairs(m)]
        return [load(study.descriptors / (pair_path(*pair) + ".json")) for pair in pairs]
    except (OSError, ValueError, LterrorError):
        return None


#: what reproduce writes at the top of its folder, and its record of having written them
OWN_FILES = ("index.html", "findings.json", "mse_vs_n/integrand.png")
RECORD = ".lterror-reproduce-out.json"


def _claim(out: Path) -> None:
    """Refuse a folder holding a file at one of reproduce's names that reproduce did not write (no
    record of it there): nothing of the user's is overwritten. Then record the folder as ours."""
    from lterror.io.atomic import atomic_write_text

    if not (out / RECORD).is_file():
        foreign = [name for name in OWN_FILES if (out / name).exists()]
        if foreign:
            raise InputError(f"{out / foreign[0]}: exists and was not written by `lterror reproduce`; choose "
                             "another --out folder (or move the file away)")
        atomic_write_text(out / RECORD, json.dumps({"written_by": "lterror reproduce", "files": list(OWN_FILES)}))


def _done_pairs(manifest) -> list[dict]:
    """One row per (scene, algorithm or rung) with finished runs, in the study's order."""
    seen, out = set(), []
    for row in manifest.runs(status="done"):
        key = (row["scene"], row["algorithm"])
        if key not in seen:
            seen.add(key)
            out.append(row)
    return out


def reproduce(*, mode: str = "default", only: Iterable[str] | None = None, out: str | os.PathLike | None = None,
              workers: int | None = None, progress: bool = True, client=None, log=None) -> Outcome:
    """Run the paper's experiments (METHOD.md section 5) and check their findings.

    Parameters
    ----------
    mode : {"quick", "default", "full"}
        ``quick``: tiny sizes and only the robust findings (the test suite runs it); ``default``:
        128x128, N = 40 (about 90 minutes on 2 cores); ``full``: the paper's sizes (512x512,
        N = 4000, about 10 s per run: a cluster's work).
    only : iterable of str, optional
        Experiment names (:data:`lterror.reproduce.EXPERIMENTS`) to run; default: those of the mode.
    out : path-like, optional
        Output folder (default ``lterror-reproduce-<mode>``): one study directory per study, each
        with its report; ``index.html`` (the summary table linking them) and ``findings.json``.
        Resumable: a second call renders nothing and checks again.
    workers : int, optional
        Worker processes per study (default: fill the cores).
    client : distributed.Client, optional
        Generate on a Dask cluster.
    log : callable, optional
        Called with one line per experiment started (default: printed to stderr).

    Returns
    -------
    Outcome
        The findings, in order; ``outcome.failed`` lists those that failed.
    """
    if mode not in MODES:
        raise InputError(f"mode {mode!r} is not one of {', '.join(MODES)}")
    m = MODES[mode]
    names = list(m.experiments) if only is None else list(only)
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown:
        raise InputError(f"unknown experiment{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}; choose from "
                         f"{', '.join(EXPERIMENTS)}")
    if "chains" in names and "pt_vs_pssmlt" not in names:
        names.insert(names.index("chains"), "pt_vs_pssmlt")  # its ensembles are that experiment's ajar study
    out_dir = Path(out if out is not None else f"{DEFAULT_OUT}-{mode}").resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    _claim(out_dir)
    say = log or (lambda line: print(line, file=sys.stderr, flush=True))
    ctx = _Context(out_dir, m, workers=workers, progress=progress, client=client)
    findings, seconds = [], {}
    for name in names:
        exp = EXPERIMENTS[name]
        minutes = exp.minutes.get(mode, 0)
        say(f"lterror reproduce: {name}: {exp.title} (about {minutes:g} min on 2 cores at {mode} size)")
        ctx.experiment = name
        t0 = time.perf_counter()
        if mode == "quick" and name not in m.experiments:
            found = [not_checked(name, exp.title, "-", "not run in quick mode (its sizes do not fit)")]
        else:
            found = exp.run(ctx)
        seconds[name] = time.perf_counter() - t0
        findings += found
    index, js = _write(out_dir, mode, names, findings, seconds, ctx.links)
    return Outcome(out_dir, mode, findings, seconds, index, js, rendered=ctx.rendered)


def _write(out: Path, mode: str, names: list[str], findings: list[Finding], seconds: dict[str, float],
           links: dict[str, list[tuple[str, str]]]) -> tuple[Path, Path]:
    from lterror.io.atomic import atomic_write_text
    from lterror.reproduce.page import summary_page

    js = out / "findings.json"
    atomic_write_text(js, json.dumps([f.as_json() for f in findings], indent=1) + "\n")
    index = out / "index.html"
    atomic_write_text(index, summary_page(mode=mode, experiments=[EXPERIMENTS[n] for n in names],
                                          findings=findings, seconds=seconds, links=links))
    return index, js


def findings_table(findings: list[Finding]):
    """The findings as a rich table (finding, measured, interval, threshold, verdict)."""
    from rich.table import Table

    table = Table(title="lterror reproduce: the paper's findings")
    for col in ("experiment", "finding", "measured", "interval", "threshold", "verdict"):
        table.add_column(col, justify="right" if col in ("measured", "interval") else "left")
    for f in findings:
        measured = "-" if f.measured is None else f"{f.measured:.3g}"
        interval = "-" if f.interval is None else f"{f.interval[0]:.3g} - {f.interval[1]:.3g}"
        style = {"pass": "green", "fail": "bold red", "not checked": "yellow"}.get(f.verdict, "")
        table.add_row(f.experiment, f.finding + (f" ({f.note})" if f.note else ""), measured, interval,
                      f.threshold, f"[{style}]{f.verdict}[/]" if style else f.verdict)
    return table
