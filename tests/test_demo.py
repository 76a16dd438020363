"""`lterror demo --quick`: generate, analyse, report, print, end to end on real renders."""

from __future__ import annotations

from click.testing import CliRunner

from lterror.cli import main
from lterror.manifest import Manifest


def test_quick_demo(tmp_path):
    out = tmp_path / "demo"
    res = CliRunner().invoke(main, ["demo", "--quick", "--out", str(out), "--workers", "2"])
    assert res.exit_code == 0, res.output
    assert "equal-time comparison" in res.output and "ptracer" in res.output
    assert str(out / "descriptors") in res.output.replace("\n", "")
    m = Manifest(out)
    assert m.pairs() == [("caustic", "pt"), ("caustic", "ptracer")]
    assert len(m.runs()) == 16
    assert sorted(p.name for p in (out / "descriptors").glob("*.json")) == ["caustic--pt.json",
                                                                           "caustic--ptracer.json"]
    assert (out / "report" / "index.html").is_file()
    # a second demo resumes: nothing is rendered again
    res2 = CliRunner().invoke(main, ["demo", "--quick", "--out", str(out), "--no-report"])
    assert res2.exit_code == 0 and "0 rendered now, 16 already done" in " ".join(res2.output.split())
