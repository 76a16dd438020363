"""What the report shows of the descriptors' statistics: the tail diagnosis beside each mse interval
(and its warnings for a heavy tail and for few runs), bias² with its interval, the corrected mse of
reference-less sections and the ranking by it, runs dropped for non-finite pixels, the verdicts of
compare(); and separate sections for descriptors that are not comparable."""

from __future__ import annotations

import dataclasses
import html as htmlib
import re
import shutil

import numpy as np
import pytest

from lterror.report import compare, report
from lterror.report._style import palette
from lterror.report.html import HEAVY_TAIL_TEXT, _plus_minus, _sections, _table, _table_notes, tail_diagnosis


def _rows_html(table: str) -> dict[str, str]:
    """Table body rows by the (unescaped) algorithm name in their first cell."""
    body = table.split("<tbody>")[1].split("</tbody>")[0]
    rows = {}
    for tr in re.findall(r"<tr[^>]*>.*?</tr>", body):
        first = re.search(r"</span>(.*?)(?:<sup|</td>)", tr).group(1)
        rows[htmlib.unescape(first)] = tr
    return rows


def _table_of(ds, **kw) -> str:
    return _table(compare(ds), ds, palette([d.name for d in ds]), **kw)


def _variant(d, **changes):
    v = dataclasses.replace(d, **{"channels": {}, **changes})
    return v


def test_each_row_shows_the_tail_index_beside_the_interval_and_bias_with_its_interval(report_data):
    ds = [report_data["pt"], report_data["mlt"]]
    rows = _rows_html(_table_of(ds))
    assert set(rows) == {d.name for d in ds}
    for d in ds:
        assert d.tail_index is not None and d.n == 24 and d.bias2_ci95 is not None
        cell = re.search(r'<td class="mse">(.*?)</td>', rows[d.name]).group(1)
        # the tail index beside the mse interval, alpha +- its standard error
        assert cell.startswith(htmlib.escape(f"{float(d.mse):.3g}", quote=True) + " [")
        assert f"tail index α = {_plus_minus(d.tail_index, d.tail_index_se)} (Hill, on the {d.tail_k} largest of 24)" \
            in cell
        assert "heavy tail" not in cell and "few runs" not in cell  # alpha >= 2, N = 24
        # bias2 with its jackknife interval and the statement read from it
        lo, hi = d.bias2_ci95
        assert f"{lo:.3g}&ndash;{hi:.3g}" in rows[d.name]
        assert ("bias significant" if d.bias_significant else "bias not significant") in rows[d.name]
    assert _plus_minus(1.6, 0.6) == "1.6 ± 0.6" and _plus_minus(41.8, 18.7) == "42 ± 19"
    assert _plus_minus(0.354, 0.158) == "0.35 ± 0.16"


def test_heavy_tail_and_few_runs_are_warned_about_beside_the_number(report_data):
    mlt = report_data["mlt"]
    heavy = _variant(report_data["small"], name=mlt.name, heavy_tail=True, tail_index=1.6, tail_index_se=0.6,
                     tail_k=5)
    rows = _rows_html(_table_of([heavy]))
    cell = re.search(r'<td class="mse">(.*?)</td>', rows[mlt.name]).group(1)
    assert "tail index α = 1.6 ± 0.6" in cell
    assert f'<div class="warn heavy-tail">&#9888; {htmlib.escape(HEAVY_TAIL_TEXT)}</div>' in cell
    assert HEAVY_TAIL_TEXT == "heavy tail: intervals unreliable, the 90–100 % band of the ESE is the honest summary"
    assert '<div class="warn few-runs">&#9888; few runs (N = 12): intervals are approximate</div>' in cell
    # the note below the table names the heavy-tailed algorithm, escaped, and points to the measurements
    (note, *_) = _table_notes([heavy], refless=False)
    assert "Heavy-tailed here: mlt &lt;script&gt;alert(1)&lt;/script&gt; &amp; co" in note
    assert "<script" not in note and "docs/statistics.md" in note and "N = 12" in note


def test_tail_index_that_was_not_estimated_says_why(report_data, few_runs):
    from lterror import load

    three = load(few_runs[3] / "n3.json")
    assert three.tail_index is None
    assert tail_diagnosis(three)[0] == ("tail", "tail index not estimated (fewer than 6 runs)")
    assert ("warn few-runs", "few runs (N = 3): intervals are approximate") in tail_diagnosis(three)
    old = _variant(report_data["pt"], tail_index=None, tail_index_se=None, tail_k=None)
    assert "written by an earlier lterror" in tail_diagnosis(old)[0][1]
    flat = _variant(report_data["pt"], tail_index=None, tail_index_se=None, tail_k=5)  # alpha = inf in the JSON
    assert tail_diagnosis(flat)[0][1] == "tail index α = ∞ (Hill, on the 5 largest of 24: no tail)"
    assert tail_diagnosis(_variant(report_data["pt"], tail_index=float("inf")))[0][1].startswith("tail index α = ∞")


def test_verdict_cells_show_the_texts_of_compare(report_data):
    pt, mlt = report_data["pt"], report_data["mlt"]
    rows = compare([pt, mlt])
    cells = {n: re.search(r'<td class="verdict">(.*?)</td>', tr).group(1)
             for n, tr in _rows_html(_table_of([pt, mlt])).items()}
    for r in rows:
        assert cells[r.name] == htmlib.escape(r.verdict, quote=True)
    assert cells["pt"].startswith("lowest error: significantly below every other algorithm")
    # an algorithm 0.1 % worse in every run (the same runs are refused): tied, and the verdict says so
    twin = _variant(pt, name="pt <b>twin</b>", mse=1.001 * pt.mse, mse_corrected=1.001 * pt.mse_corrected,
                    mse_per_run=1.001 * np.asarray(pt.mse_per_run))
    cells = {n: re.search(r'<td class="verdict">(.*?)</td>', tr).group(1)
             for n, tr in _rows_html(_table_of([pt, twin])).items()}
    best = next(c for c in cells.values() if "tied for the lowest error" in c)
    assert "not significantly below" in best and "<b>" not in "".join(cells.values())


def test_reference_less_section_shows_the_corrected_mse_and_ranks_by_it(refless_data, tmp_path, quick_figures):
    pt, mlt = refless_data["pt"], refless_data["mlt"]
    assert (pt.n, mlt.n) == (24, 12) and pt.refless_factor == pytest.approx(23 / 24)
    page = report(refless_data["folder"], out=tmp_path / "r").read_text()
    table = page.split('<table class="comparison">')[1].split("</table>")[0]
    head = table.split("</thead>")[0]
    assert "mse corrected" in head and "corrected mse / best" in head and "bias&sup2;" not in head
    rows = _rows_html('<table class="comparison">' + table)
    for d, f in ((pt, "0.9583"), (mlt, "0.9167")):
        lo, hi = d.mse_corrected_ci95
        assert f"{d.mse_corrected:.3g} [{lo:.3g}&ndash;{hi:.3g}]" in rows[d.name] and f"factor f = {f}" in rows[d.name]
    # the ratio is that of the corrected mse, and the page says that the ranking uses it
    other = next(r for r in compare([pt, mlt]) if not r.is_best)
    assert other.ratio == pytest.approx(mlt.mse_corrected / pt.mse_corrected)
    assert f"{other.ratio:.3g} [" in rows[other.name]
    note = page.split('class="note refless"')[1].split("</p>")[0]
    assert "mse / f" in note and "the ranking, the ratios and the verdicts use it" in note
    assert "few runs (N = 12)" in rows[mlt.name] and "few runs" not in rows[pt.name]


def test_dropped_runs_make_the_figures_conditional_on_finite_runs(report_data):
    d = _variant(report_data["small"], drop_nonfinite_runs=True,
                 dropped_runs=[{"path": "/runs/<b>nan</b>.exr", "nonfinite_pixels": 3}])
    notes = "".join(_table_notes([d], refless=False))
    assert "conditional on finite runs" in notes and "1 run with non-finite pixels was dropped" in notes
    assert "/runs/&lt;b&gt;nan&lt;/b&gt;.exr" in notes and "<b>" not in notes
    assert "1 dropped" in _rows_html(_table_of([d]))["small"]
    # the option recorded without any run dropped: still said
    none = _variant(report_data["small"], drop_nonfinite_runs=True)
    assert "no run had non-finite pixels" in "".join(_table_notes([none], refless=False))
    assert "conditional on finite runs" not in "".join(_table_notes([report_data["small"]], refless=False))


#: the four ways two descriptors of one scene and algorithm may not be comparable
MISMATCH = {
    "error": dict(error="relative"),
    "reference": dict(reference="mean"),
    "channel": dict(channel="R"),
    "region": "full",
}


def _mismatched(d, kind, **extra):
    changes = MISMATCH[kind]
    if changes == "full":  # the same 64x64 pixels, but analysed as the full image
        changes = dict(region={**d.region, "mode": "full"})
    return _variant(d, **changes, **extra)


@pytest.mark.parametrize("kind", sorted(MISMATCH))
def test_non_comparable_descriptors_are_never_in_one_table(report_data, kind):
    pt = report_data["pt"]
    other = _mismatched(pt, kind)
    sections = _sections([pt, other, report_data["mlt"]])
    assert len(sections) == 2
    assert sorted(len(s.descriptors) for s in sections) == [1, 2]
    assert len({s.title for s in sections}) == 2  # the titles say which is which
    for s in sections:
        compare(s.descriptors)  # compare() refuses non-comparable ones: every table is comparable


@pytest.mark.parametrize("kind", sorted(MISMATCH))
def test_report_of_non_comparable_descriptors_has_two_sections(report_data, tmp_path, kind, quick_figures):
    pt = report_data["pt"]
    pt.save(tmp_path / "d" / "a")
    _mismatched(pt, kind).save(tmp_path / "d" / "b")
    page = report(tmp_path / "d", out=tmp_path / "r").read_text()
    assert page.count('<section id="scene-') == 2 and page.count('<table class="comparison">') == 2
    assert page.count('class="swatch"') == 2  # one row each: neither left out as a duplicate
    titles = re.findall(r"<h2>(.*?)</h2>", page)[:2]
    assert len(set(titles)) == 2 and all(t.startswith("box &lt;script&gt;") for t in titles)
    assert "left out" not in page


def test_report_of_non_comparable_descriptors_from_the_command_line(report_data, tmp_path, quick_figures):
    from click.testing import CliRunner

    from lterror.cli import main

    pt = report_data["pt"]
    pt.save(tmp_path / "d" / "a")
    _mismatched(pt, "error").save(tmp_path / "d" / "b")
    res = CliRunner().invoke(main, ["report", str(tmp_path / "d"), "--out", str(tmp_path / "r")])
    assert res.exit_code == 0, res.output
    page = (tmp_path / "r" / "index.html").read_text()
    assert re.findall(r"<h2>.*?, (absolute|relative) error</h2>", page) == ["absolute", "relative"]


def test_section_titles_say_what_differs(report_data):
    pt = report_data["pt"]
    titles = sorted(s.title for s in _sections([pt, _mismatched(pt, "reference"), _mismatched(pt, "region")]))
    scene = pt.scene
    assert titles == sorted([f"{scene}, center 64x64 region, against a reference",
                             f"{scene}, center 64x64 region, reference-less",
                             f"{scene}, full 64x64 region, against a reference"])


def test_report_of_the_example_names_the_statistics(study_dir, tmp_path, quick_figures):
    """The whole page, from a study: every row has its tail index, the notes explain it."""
    shutil.copytree(study_dir, tmp_path / "study")
    page = report(tmp_path / "study", out=tmp_path / "r").read_text()
    table = page.split('<table class="comparison">')[1].split("</table>")[0]
    assert table.count("tail index α = ") == 2 and table.count("bias not significant") \
        + table.count("bias significant") == 2
    assert 'class="note tail-note"' in page and "Hill" in page
    # the page's general text on simultaneous intervals stays
    assert "the ratio intervals of a scene are simultaneous" in page


def test_a_reference_of_known_noise_shows_the_values_it_is_subtracted_from(report_data):
    pt = report_data["pt"]
    assert pt.reference_noise_known is True and pt.reference_noise_mse == 0.0  # the example's exact truth
    unknown = "".join(_table_notes([_variant(pt, reference_noise_known=False, reference_noise_mse=None,
                                             reference_noise_bias2=None)], refless=False))
    assert "noise is unknown for pt" in unknown
    known = _variant(pt, reference_noise_known=True, reference_noise_mse=0.1 * pt.mse, reference_noise_bias2=1e-6,
                     mse_corrected=0.9 * pt.mse, mse_corrected_ci95=(0.85 * pt.mse, 0.95 * pt.mse),
                     bias2_corrected=pt.bias2 - 1e-6)
    row = _rows_html(_table_of([known]))["pt"]
    cell = re.search(r'<td class="mse">(.*?)</td>', row).group(1)
    assert f"noise subtracted: {0.9 * pt.mse:.3g} [{0.85 * pt.mse:.3g}&ndash;{0.95 * pt.mse:.3g}]" in cell
    # bias2_ci95 is about the corrected bias2: that is the value shown beside it
    assert f"<td>{known.bias2_corrected:.3g} [" in row and f"<td>{pt.bias2:.3g} [" not in row
    notes = "".join(_table_notes([known], refless=False))
    assert "its own noise is known" in notes and "noise is unknown" not in notes


def test_an_interval_of_fewer_than_four_runs_says_it_is_student_t(few_runs):
    from lterror import load

    d = load(few_runs[3] / "n3.json")
    assert d.interval_method == "student-t"
    cell = re.search(r'<td class="mse">(.*?)</td>', _rows_html(_table_of([d]))["n3"]).group(1)
    assert "Student t interval (fewer than 4 runs)" in cell
