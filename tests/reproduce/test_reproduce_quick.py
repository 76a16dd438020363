"""`lterror reproduce --quick` end to end: real renders (Mitsuba 3 and LuxCore at 64x64, N = 12),
the summary page and findings.json; a second call renders nothing and checks again.

The checked findings at this size have wide margins (measured here: the mean images' differing
share 0.05 against 0.25, ldsampler's MSE 0.07 of independent's, interval 0.05-0.08, the integrand
within 6 % where 60 % is allowed); the four smaller-N checks have a nominal false-failure chance of
at most 2 % (99.5 % intervals), and the renders are deterministic for their seeds, so a failure
here is a regression, not chance. Rows not robust at this size are "measured" rows."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from lterror.cli import main
from lterror.reproduce import reproduce

BUDGET_SECONDS = 150
KEYS = {"experiment", "finding", "measured", "interval", "threshold", "verdict", "note"}


@pytest.mark.slow
def test_quick_reproduction_end_to_end_and_resumed(tmp_path):
    import warnings

    from lterror.errors import LterrorWarning

    out = tmp_path / "repro"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", LterrorWarning)
        first = reproduce(mode="quick", out=out, workers=2, progress=False, log=lambda line: None)
    assert first.rendered > 0
    # the quick mode's references are the mean of few runs: the analysis may say so, and nothing else
    said = [str(w.message) for w in caught if issubclass(w.category, LterrorWarning)]
    assert all(m.startswith("the reference's own noise is ") and "render the reference with more runs" in m
               for m in said), said
    rows = json.loads((out / "findings.json").read_text())
    assert isinstance(rows, list) and rows and all(set(r) == KEYS for r in rows)
    verdicts = {r["verdict"] for r in rows}
    assert verdicts <= {"pass", "measured", "not checked"}, [r for r in rows if r["verdict"] == "fail"]
    checked = [r for r in rows if r["verdict"] == "pass"]
    assert {r["experiment"] for r in checked} == {"pt_vs_pssmlt", "smaller_n", "mse_vs_n", "samplers"}
    html = (out / "index.html").read_text()
    assert "<script" not in html and html.count('<td class="pass">pass</td>') == len(checked)
    # every study's report is linked and exists
    hrefs = [part.split('"')[0] for part in html.split('<a href="')[1:]]
    assert len(hrefs) >= 5 and all((out / h).is_file() for h in hrefs)

    # resumable: nothing is rendered again, the same findings come back (through the CLI, exit 0)
    res = CliRunner().invoke(main, ["reproduce", "--quick", "--out", str(out), "--no-progress", "--workers", "2"])
    assert res.exit_code == 0, res.output
    assert "findings:" in res.output and "pt_vs_pssmlt" in res.output
    again = json.loads((out / "findings.json").read_text())
    assert [(r["finding"], r["verdict"], r["measured"]) for r in again] == [(r["finding"], r["verdict"], r["measured"])
                                                                             for r in rows]
    assert not list(out.rglob("*.partial"))


def test_unknown_experiment_and_mode_are_clear_errors(tmp_path):
    res = CliRunner().invoke(main, ["reproduce", "--only", "nope", "--out", str(tmp_path / "x")])
    assert res.exit_code == 2 and "unknown experiment nope; choose from pt_vs_pssmlt" in res.output
    from lterror.errors import InputError

    with pytest.raises(InputError, match="mode 'huge' is not one of quick, default, full"):
        reproduce(mode="huge", out=tmp_path / "y")


def test_a_folder_with_a_file_of_its_own_names_is_refused(tmp_path):
    """Nothing of the user's is overwritten: an index.html that reproduce did not write stops it
    before anything is rendered, with the file named."""
    from lterror.errors import InputError

    (tmp_path / "index.html").write_text("mine")
    with pytest.raises(InputError, match="index.html: exists and was not written by `lterror reproduce`"):
        reproduce(mode="quick", out=tmp_path, log=lambda line: None)
    assert (tmp_path / "index.html").read_text() == "mine" and not (tmp_path / ".lterror-reproduce-out.json").exists()
