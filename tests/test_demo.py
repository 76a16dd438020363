"""`lterror demo --quick`: generate, analyse, report, print, end to end on real renders."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

import lterror
from lterror.cli import main
from lterror.manifest import Manifest
from lterror.report.compare import DISAGREEMENT_SHARE, mean_disagreement

BUDGET_SECONDS = 60


@pytest.mark.slow
def test_quick_demo(tmp_path):
    out = tmp_path / "demo"
    res = CliRunner().invoke(main, ["demo", "--quick", "--out", str(out), "--workers", "2"])
    assert res.exit_code == 0, res.output
    assert "equal-time comparison" in res.output and "pssmlt" in res.output
    assert str(out / "descriptors") in res.output.replace("\n", "")
    m = Manifest(out)
    assert m.pairs() == [("caustic", "pt"), ("caustic", "pssmlt")]
    assert len(m.runs()) == 16
    assert sorted(p.relative_to(out / "descriptors").as_posix() for p in (out / "descriptors").rglob("*.json")) \
        == ["caustic/pssmlt.json", "caustic/pt.json"]
    html = (out / "report" / "index.html").read_text(encoding="utf-8")
    # both converge to the same image: the share of pixels whose mean images differ (per-pixel
    # p < 0.05) stays below the report's threshold DISAGREEMENT_SHARE = 0.25, so no warning. (A
    # systematic difference, such as the light tracer's black glass sphere, gives 0.27-0.33.)
    # False-failure rate at most 3e-6: the share's distribution at these settings (caustic 32x32,
    # 4 spp, pt against pssmlt, 8 runs each), measured from 96 runs of each, 20000 draws of 8 + 8
    # (computed as mean_disagreement does): mean 0.0425, sd 0.0065, largest 0.071; Markov's
    # inequality on its measured 4th central moment gives P(share > 0.25) <= 2.9e-6 (on the 2nd,
    # Chebyshev: 1e-3; on the 6th: 1.5e-8).
    descs = {d.algorithm: d for d in (lterror.load(p) for p in sorted((out / "descriptors").rglob("*.json")))}
    share = mean_disagreement(descs["pt"], descs["pssmlt"])
    assert share is not None and share <= DISAGREEMENT_SHARE, share
    assert "differ significantly" not in html
    # the tail diagnosis of PSSMLT's per-run MSEs is shown in its row, beside its mse interval
    table = html.split('<table class="comparison">')[1].split("</table>")[0]
    row = next(tr for tr in table.split("<tr")[2:] if ">pssmlt<" in tr)
    assert "tail index" in row, row
    # PSSMLT's settings are recorded per run
    mlt = m.runs(algorithm="pssmlt")
    assert len(mlt) == 8 and all(r["renderer"] == "luxcore" and r["extra"]["sampler"] == "metropolis"
                                 and r["extra"]["large_step_rate"] == 0.5 for r in mlt), mlt[0]
    # a second demo resumes: nothing is rendered again
    res2 = CliRunner().invoke(main, ["demo", "--quick", "--out", str(out), "--no-report"])
    assert res2.exit_code == 0 and "0 rendered now, 16 already done" in " ".join(res2.output.split())
