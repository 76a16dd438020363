"""The HTML report in a real headless Chromium: it loads cleanly from file://, images decode, the
table has a row per algorithm, names are escaped; plus the report's content without a browser."""

from __future__ import annotations

import os
import re
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from lterror.report import report

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
         "--no-first-run"]


@pytest.fixture(scope="module")
def written(study_dir, tmp_path_factory) -> Path:
    return report(study_dir, out=tmp_path_factory.mktemp("report") / "report")


@pytest.fixture(scope="module")
def browser():
    missing = None
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        missing = "the playwright Python package is not installed (pip install playwright)"
    if missing is None and not CHROMIUM.is_file():
        missing = f"{CHROMIUM} not found (apt-get install chromium)"
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"browser test cannot run in CI: {missing}")
        pytest.skip(f"browser test skipped: {missing}")
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
        yield b
        b.close()


@pytest.mark.slow
def test_report_in_chromium(written, browser, artifacts_dir, report_data):
    page = browser.new_page(viewport={"width": 1300, "height": 900})
    console, failed, dialogs, requests = [], [], [], []
    page.on("console", lambda m: console.append(f"{m.type}: {m.text}") if m.type in ("error", "warning") else None)
    page.on("pageerror", lambda e: console.append(f"pageerror: {e}"))
    page.on("requestfailed", lambda r: failed.append(r.url))
    page.on("request", lambda r: requests.append(r.url))
    page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
    page.goto(written.resolve().as_uri(), wait_until="load")
    assert console == [] and failed == [] and dialogs == []
    # nothing but the page itself and its inline data: no network, no files beside it are needed
    assert [u for u in requests if not u.startswith("data:")] == [written.resolve().as_uri()]
    widths = page.evaluate("Array.from(document.images).map(i => i.complete ? i.naturalWidth : 0)")
    # per scene: ESE, the ESE means with their intervals, SDpp, covariance, mean image, per algorithm
    # MSE versus N and an outlier figure; then where in the image (issue 15): mlt's winner map against
    # pt and the 2D spectra (and the bias maps with a reference, the local ESE with tiles)
    maps = page.evaluate("document.querySelectorAll('img[alt^=\"winner map\"], img[alt=\"bias maps\"], "
                         "img[alt=\"2D error spectra\"], img[alt=\"local ESE\"]').length")
    assert maps >= 2 and len(widths) == 9 + maps and all(w > 0 for w in widths), widths
    rows = page.evaluate("Array.from(document.querySelectorAll('table.comparison tbody tr'))"
                         ".map(r => r.cells[0].innerText.trim())")
    assert sorted(rows) == sorted(["pt", report_data["mlt"].name])
    # the names are text, not markup: shown literally, and no script element exists
    assert page.evaluate("document.scripts.length") == 0
    assert page.inner_text("h2 >> nth=0") == report_data["pt"].scene
    page.screenshot(path=str(artifacts_dir / "report.png"), full_page=True)
    page.close()


def test_report_content(written, study_dir, report_data):
    html = written.read_text()
    assert "<script" not in html.lower()
    assert "box &lt;script&gt;alert(&#x27;scene&#x27;)&lt;/script&gt;" in html
    assert "mlt &lt;script&gt;alert(1)&lt;/script&gt; &amp; co" in html
    # settings as the study recorded them in its descriptors: renderer and version, seeds range
    assert "example-model 0.1.0" in html and "100000-100023" in html
    # the per-second caveat of METHOD.md section 4 and the verdict
    assert "quasi-Monte Carlo" in html and "Markov chains" in html
    # the fixture's data and the bootstrap's seed are fixed: pt's error (white noise 0.5) is about
    # 1/74 of the MLT-like one's (blotches and a firefly in every run), interval 0.0097-0.019
    ratio = report_data["pt"].mse / report_data["mlt"].mse
    assert ratio < 0.05
    shown = re.search(r"pt has lower error than mlt &lt;script&gt;alert\(1\)&lt;/script&gt; &amp; co: "
                      r"ratio ([0-9.]+), 95 % interval ([0-9.]+)-([0-9.]+)", html)
    assert shown is not None
    assert float(shown[1]) == pytest.approx(ratio, rel=0.05) and float(shown[2]) < ratio < float(shown[3]) < 0.05
    assert "no significant difference between pt and mlt" not in html
    figures = written.parent / "figures"
    assert {p.name for p in figures.rglob("ese.*")} == {"ese.svg", "ese.pdf", "ese.png"}
    # MSE versus N of both algorithms, against the descriptors' reference (the model's truth)
    assert len(list(figures.rglob("mse-vs-n-*.png"))) == 2 and len(list(figures.rglob("mse-vs-n-*.svg"))) == 2
    section = html.split("<h3>MSE versus N</h3>")[1].split("<h3>")[0]
    assert section.count("against the reference") == 2 and "not shown" not in section
    assert not list(written.parent.rglob(".*.partial"))
    # beside each mse interval its tail index; the interval of each ESE mean curve in a figure of its own
    table = html.split('<table class="comparison">')[1].split("</table>")[0]
    assert table.count("tail index α = ") == 2 and table.count('class="verdict"') == 2
    assert {p.name for p in figures.rglob("ese-mean.*")} == {"ese-mean.svg", "ese-mean.png"}
    ids = {el.get("id") for el in ET.parse(next(figures.rglob("ese-mean.svg"))).getroot().iter()}
    assert {"ese-ci-0", "ese-ci-1", "ese-mean-0", "ese-mean-1"} <= ids and "ese-tail-0" not in ids
    # MSE versus N: the band of the N-run estimate, and what a proxy curve cannot show
    assert section.count("grey band around it") == 2 and section.count("slope &minus;1 by construction") == 2
    assert "a convergence study" in section


@pytest.mark.slow
def test_report_of_a_folder_of_descriptors(report_data, tmp_path):
    folder = tmp_path / "descs"
    shutil.copytree(report_data["descriptors_dir"], folder)
    index = report(folder)
    assert index == folder / "report" / "index.html"
    html = index.read_text()
    assert "not of a study: no study file or times" in html and html.count('class="swatch"') == 2


def test_report_without_descriptors_is_a_clear_error(tmp_path):
    from lterror.errors import InputError

    with pytest.raises(InputError, match="no descriptors"):
        report(tmp_path)
