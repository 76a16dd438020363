"""The summary page of ``lterror reproduce`` (``index.html``): the findings table linking each
experiment's study reports. jinja2 with autoescape: every name and note is escaped."""

from __future__ import annotations

import functools
import platform
import socket
from datetime import datetime, timezone

import jinja2

from lterror.reproduce.checks import FAIL, MEASURED, NOT_CHECKED, PASS, Finding


@functools.cache
def _env() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.PackageLoader("lterror.reproduce", "templates"),
                              autoescape=True, undefined=jinja2.StrictUndefined)


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.3g}"


def summary_page(*, mode: str, experiments, findings: list[Finding], seconds: dict[str, float],
                 links: dict[str, list[tuple[str, str]]]) -> str:
    """The page's HTML."""
    from lterror import __version__

    rows = [{"experiment": f.experiment, "finding": f.finding, "note": f.note, "measured": _fmt(f.measured),
             "interval": "-" if f.interval is None else f"{_fmt(f.interval[0])} - {_fmt(f.interval[1])}",
             "threshold": f.threshold, "verdict": f.verdict, "css": f.verdict.replace(" ", "-")} for f in findings]
    counts = {"pass": 0, "fail": 0, "measured": 0, "not_checked": 0}
    for f in findings:
        counts[{PASS: "pass", FAIL: "fail", MEASURED: "measured", NOT_CHECKED: "not_checked"}[f.verdict]] += 1
    exps = [{"name": e.name, "title": e.title, "paper": e.paper, "links": links.get(e.name, []),
             "seconds": f"{seconds.get(e.name, 0.0):.0f} s here"} for e in experiments]
    return _env().get_template("index.html").render(
        mode=mode, version=__version__, written=datetime.now(timezone.utc).isoformat(timespec="seconds"),
        host=socket.gethostname() or platform.node(), counts=counts, findings=rows, experiments=exps)
