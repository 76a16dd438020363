"""End to end on a real renderer: a tiny Mitsuba 3 study, analysed, then reported."""

from __future__ import annotations

import re

import mitsuba

from lterror.analysis import analyze_study
from lterror.report import report
from lterror.runner import generate

STUDY = """
name = "tiny <b>study</b>"
seed = 3
runs = 4
resolution = [32, 32]
[[scene]]
name = "cornell"
[[algorithm]]
name = "pt"
renderer = "mitsuba"
integrator = "path"
sampler = "independent"
max_depth = 3
spp = 1
[[algorithm]]
name = "pt <i>ld</i>"
renderer = "mitsuba"
integrator = "path"
sampler = "ldsampler"
max_depth = 3
spp = 1
"""


def test_report_of_a_mitsuba_study(tmp_path):
    toml = tmp_path / "study.toml"
    toml.write_text(STUDY)
    study = tmp_path / "study"
    assert generate(toml, out=study, progress=False, workers=2).ok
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
    # the settings come from the manifest: renderer and its version, runs, seeds, machine
    settings = html.split('id="settings"')[1]
    assert f"mitsuba {mitsuba.__version__}" in settings
    assert settings.count("4 done") == 2
    assert re.search(r"<td>\d+-\d+</td>", settings)  # the seeds range
    assert "tiny &lt;b&gt;study&lt;/b&gt;" in settings  # the study file, escaped
