"""The report reads descriptors only (issue 11, part 1): the MSE-versus-N curves and the best,
median and worst runs' error images are stored by the analysis, so a study's descriptors sent
without their runs and manifest still give the whole report."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

import lterror
from lterror.analysis import analyze_study
from lterror.report import report
from lterror.report._runs import error_image, reference_plane
from lterror.report.mse_vs_n import curves_from_runs


def test_stored_curves_and_error_images_equal_those_from_the_runs(report_data):
    d = report_data["pt"]  # analysed against the true mean
    y_ref = reference_plane(d)
    from lterror.io.images import read_image
    from lterror.report._runs import region_plane

    planes = [read_image(r["path"]) for r in d.runs]
    full = curves_from_runs((region_plane(d, p) for p in planes), y_ref)
    at = [list(full.k).index(k) for k in d.mse_vs_n_k]
    assert list(d.mse_vs_n_k[:4]) == [2, 3, 4, 6] and d.mse_vs_n_k[-1] == d.n
    np.testing.assert_allclose(d.mse_vs_n_proxy, full.proxy[at], rtol=1e-12)
    np.testing.assert_allclose(d.mse_vs_n_naive, full.naive[at], rtol=1e-12)
    for image, i in zip(d.run_errors, d.run_errors_index):
        np.testing.assert_allclose(image, error_image(d, int(i), y_ref), rtol=1e-6, atol=1e-6 * np.abs(image).max())
    m = d.mse_per_run
    assert [m[i] for i in d.run_errors_index] == [m.min(), np.sort(m)[(m.size - 1) // 2], m.max()]


def test_a_study_without_its_runs_and_manifest_gives_the_whole_report(tiny_study_copy, tmp_path):
    analyze_study(tiny_study_copy)
    sent = tmp_path / "sent"
    shutil.copytree(tiny_study_copy / "descriptors", sent)  # what a colleague receives
    shutil.rmtree(tiny_study_copy)  # the runs and the manifest are gone
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a figure left out would be a warning
        page = report(sent, out=tmp_path / "r").read_text(encoding="utf-8")
    assert "not shown" not in page
    assert page.count('alt="MSE versus N of') == 2 and page.count('alt="error images of single runs of') == 2
    # the study's facts come with the descriptors: the renderer, and the per-second note of the
    # low-discrepancy sampler (its facts say qmc)
    settings = page.split('<section id="settings">')[1]
    assert "mitsuba 3." in settings and "not recorded</td><td>8 analysed" not in settings
    assert "Per second does not hold for pt &lt;i&gt;ld&lt;/i&gt;" in page
    back = lterror.load(next(sent.rglob("pt.json")))
    assert back.mse_vs_n_naive is None and back.mse_vs_n_proxy is not None  # reference-less: proxy only


@pytest.mark.parametrize("workers", [1, 2])
def test_stored_curves_do_not_depend_on_the_threads(report_data, workers):
    d = report_data["mlt"]
    from lterror.io.runsets import Run

    again = lterror.analyze([Run(Path(r["path"]), r["spp"], r["seconds"], r["seed"]) for r in d.runs],
                            reference=d.reference, name=d.name, workers=workers)
    np.testing.assert_allclose(again.mse_vs_n_proxy, d.mse_vs_n_proxy, rtol=1e-12)
    np.testing.assert_array_equal(again.run_errors_index, d.run_errors_index)


def test_a_moved_study_still_finds_its_runs(tiny_study_copy, tmp_path):
    """Run paths in a study's descriptors are relative to the study; a moved study resolves them
    against where it is now."""
    from lterror.report._runs import run_path

    analyze_study(tiny_study_copy)
    d = lterror.load(tiny_study_copy / "descriptors" / "cornell" / "pt.json")
    assert all(not Path(r["path"]).is_absolute() and r["path"].startswith("runs/") for r in d.runs)
    moved = Path(shutil.move(str(tiny_study_copy), tmp_path / "elsewhere"))
    d = lterror.load(moved / "descriptors" / "cornell" / "pt.json")
    assert Path(d.source) == moved and run_path(d, 0) == moved / d.runs[0]["path"] and run_path(d, 0).is_file()


def test_reference_less_error_images_come_from_the_cache_and_equal_those_from_the_runs(report_data):
    from lterror.io.runsets import Run

    d = report_data["mlt"]
    refless = lterror.analyze([Run(Path(r["path"]), r["spp"], r["seconds"], r["seed"]) for r in d.runs], name=d.name)
    y_ref = reference_plane(refless)  # the mean image: what the descriptor measured against
    for image, i in zip(refless.run_errors, refless.run_errors_index):
        np.testing.assert_allclose(image, error_image(refless, int(i), y_ref), rtol=1e-6,
                                   atol=1e-6 * np.abs(image).max())
