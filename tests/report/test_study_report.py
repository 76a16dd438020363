"""End to end on a real renderer: the suite's tiny Mitsuba 3 study, analysed, then reported."""

from __future__ import annotations

import re

import pytest

import mitsuba

from lterror.analysis import analyze_study
from lterror.report import report

@pytest.mark.slow
def test_report_of_a_mitsuba_study(tiny_study_copy):
    study = tiny_study_copy
    analyze_study(study)
    index = report(study)
    assert index == study / "report" / "index.html"
    html = index.read_text()
    # the comparison table: one row per algorithm, names escaped
    body = html.split('<table class="comparison">')[1].split("</table>")[0]
    assert body.count("<tr") == 1 + 2
    assert "pt &lt;i&gt;ld&lt;/i&gt;" in body and "<i>ld" not in html
    # the best/median/worst runs were found through the paths the descriptors list
    assert "single runs not shown" not in html and html.count("error images of single runs of") == 2
    # MSE versus N per algorithm, read from the same runs; reference-less: the proxy curve alone
    assert "MSE versus N not shown" not in html and html.count('alt="MSE versus N of') == 2
    assert "against the reference" not in html.split("<h3>MSE versus N</h3>")[1].split("<h3>")[0]
    # the settings as the study recorded them in its descriptors: renderer and version, runs, seeds
    settings = html.split('id="settings"')[1]
    assert f"mitsuba {mitsuba.__version__}" in settings
    assert settings.count("8 analysed") == 2
    assert re.search(r"<td>\d+-\d+</td>", settings)  # the seeds range
    assert "tiny &lt;b&gt;study&lt;/b&gt;" in settings  # the study file, escaped
