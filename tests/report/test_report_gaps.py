"""Nothing left out silently: a descriptor the report cannot show is named (a warning and a line on
the page), a figure it cannot draw is warned about, a descriptor it cannot use is one message, and
a study of two runs draws without a single warning."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from lterror.cli import main
from lterror.errors import InputError, LterrorWarning
from lterror.report import report


def _messages(record) -> list[str]:
    return [str(w.message) for w in record if issubclass(w.category, LterrorWarning)]


def test_descriptor_without_its_npz_is_named(small_folder, quick_figures):
    shutil.copy(small_folder / "small.json", small_folder / "small-copy.json")  # no small-copy.npz
    (small_folder / "truth.json").write_text('{"value": 9.21}')  # not a descriptor: ignored
    with pytest.warns(LterrorWarning) as record:
        html = report(small_folder).read_text()
    messages = _messages(record)
    assert len(messages) == 1, messages
    assert str(small_folder / "small-copy.json") in messages[0] and "re-run `lterror analyze`" in messages[0]
    left_out = html.split('class="note warning left-out"')[1].split("</div>")[0]
    assert "small-copy.json" in left_out and "NPZ" in left_out and "truth.json" not in html
    assert html.count('class="swatch"') == 1


def test_descriptors_below_subfolders_and_not_in_hidden_ones(report_data, tmp_path, quick_figures):
    folder = tmp_path / "descs"
    shutil.copytree(report_data["descriptors_dir"], folder / "nested" / "deeper")
    shutil.copytree(report_data["root"] / "other", folder / ".old")  # hidden: not a descriptor source
    html = report(folder).read_text()
    assert html.count('<section id="scene-') == 1 and html.count('class="swatch"') == 2


def test_two_descriptors_of_one_algorithm_keep_the_newer(small_folder, quick_figures):
    # a descriptor of an earlier lterror layout beside the current one: one table row, the other named
    old = small_folder / "old"
    old.mkdir()
    for suffix in (".json", ".npz"):
        shutil.copy(small_folder / f"small{suffix}", old / f"small{suffix}")
        os.utime(old / f"small{suffix}", (1e9, 1e9))
    with pytest.warns(LterrorWarning, match="same scene, algorithm and channel") as record:
        html = report(small_folder).read_text()
    assert len(_messages(record)) == 1 and str(old / "small.json") in _messages(record)[0]
    assert html.count('class="swatch"') == 1 and "old/small.json" in html


def test_figures_that_need_missing_runs_are_warned_about(small_folder, quick_figures):
    """A descriptor written before the analysis stored the curves and the single runs' error
    images needs its runs for those figures."""
    from lterror import load

    import dataclasses

    d = dataclasses.replace(load(small_folder / "small.json"), mse_vs_n_k=None, mse_vs_n_proxy=None,
                            mse_vs_n_naive=None, run_errors=None, run_errors_index=None)
    for r in d.runs:
        r["path"] = "/nonexistent/" + Path(r["path"]).name
    d.save(small_folder, stem="small")
    with pytest.warns(LterrorWarning) as record:
        html = report(small_folder).read_text()
    messages = _messages(record)
    assert len(messages) == 2 and all("/nonexistent/" in m for m in messages), messages
    assert any("MSE versus N not shown" in m for m in messages) and any("single runs not shown" in m for m in messages)
    assert "MSE versus N not shown" in html and "single runs not shown" in html


def test_the_report_never_opens_the_manifest_of_the_descriptors_study(small_folder, tmp_path, quick_figures):
    """The report reads descriptors only: the study a descriptor came from, with a manifest that is
    no database at all, neither stops the report nor warns."""
    from lterror.manifest import MANIFEST_NAME

    study = tmp_path / "gone-study"
    study.mkdir()
    (study / MANIFEST_NAME).write_bytes(b"not a database")
    meta = json.loads((small_folder / "small.json").read_text())
    meta["source"] = str(study)
    (small_folder / "small.json").write_text(json.dumps(meta))
    with warnings.catch_warnings():
        warnings.simplefilter("error", LterrorWarning)
        html = report(small_folder, out=tmp_path / "r").read_text()
    assert "not a database" not in html and 'id="settings"' in html


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.slow
def test_a_study_of_two_or_three_runs_reports_without_any_warning(few_runs, tmp_path, n):
    folder = shutil.copytree(few_runs[n], tmp_path / "d")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # matplotlib's "identical low and high xlims" included
        html = report(folder).read_text()
    assert "not shown" not in html and html.count('alt="MSE versus N of') == 1


_UNUSABLE = {
    "no runs": dict(n=0, mse_per_run=np.zeros(0)),
    "n disagrees": dict(mse_per_run=np.ones(5)),
    "no bins": dict(frequency=np.zeros(0), ese_mean=np.zeros(0), ese_bands=np.zeros((6, 0))),
    "empty images": dict(sdpp=np.zeros((0, 0)), covariance=np.zeros((0, 0))),
    "empty mean image": dict(mean_image=np.zeros((0, 0, 3))),
}


@pytest.mark.parametrize("change", sorted(_UNUSABLE))
def test_a_descriptor_the_figures_cannot_use_is_one_message(report_data, tmp_path, change):
    bad = dataclasses.replace(report_data["small"], channels={}, **_UNUSABLE[change])
    path = bad.save(tmp_path / "d")
    with pytest.raises(InputError, match="descriptor cannot be shown"):
        report(tmp_path / "d")
    for args in (["report", tmp_path / "d"], ["plot", "ese", path, "--out", tmp_path / "ese.svg"]):
        res = CliRunner().invoke(main, [str(a) for a in args])
        lines = res.output.strip().splitlines()
        assert res.exit_code == 2 and len(lines) == 1, res.output
        assert str(path) in lines[0] and "lterror analyze" in lines[0] and "Traceback" not in res.output
    assert not (tmp_path / "d" / "report").exists() and not (tmp_path / "ese.svg").exists()
