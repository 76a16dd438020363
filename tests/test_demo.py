"""`lterror demo --quick`: generate, analyse, report, print, end to end on real renders."""

from __future__ import annotations

from click.testing import CliRunner

from lterror.cli import main
from lterror.manifest import Manifest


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
    # both converge to the same image: no mean-image disagreement warning (a systematic difference
    # such as the light tracer's black glass sphere gives a share of 0.3, the threshold is 0.25,
    # chance about 0.05)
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
