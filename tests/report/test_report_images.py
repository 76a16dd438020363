"""Image figures: shared scales, tone mapping, and error images read back from the runs."""

from __future__ import annotations

import numpy as np
import pytest

from lterror.report import covariance_figure, mean_image_figure, outlier_figure, sdpp_figure, tonemap
from lterror.report._runs import error_image, reference_plane
from lterror.report.images import SCALE_PERCENTILE, outlier_runs, plot_sdpp, srgb


def test_sdpp_shares_one_scale_per_scene(report_data, tmp_path):
    ds = [report_data["pt"], report_data["mlt"]]
    fig = sdpp_figure(ds)
    ims = [ax.images[0] for ax in fig.axes if ax.images]
    assert len(ims) == 2
    top = np.percentile(np.concatenate([d.sdpp.ravel() for d in ds]), SCALE_PERCENTILE)
    for im, d in zip(ims, ds):
        assert im.get_clim() == pytest.approx((0.0, top))
        np.testing.assert_array_equal(im.get_array(), d.sdpp)
    assert ims[0].get_cmap().name == "magma"
    assert plot_sdpp(ds, out=tmp_path / "sdpp.png").stat().st_size > 1000


def test_covariance_is_centred_at_zero(report_data):
    fig = covariance_figure([report_data["pt"], report_data["mlt"]])
    for ax in fig.axes:
        if ax.images:
            lo, hi = ax.images[0].get_clim()
            assert lo == -hi and hi > 0


def test_tonemap_is_exposure_then_srgb():
    img = np.full((2, 2, 3), 0.25)
    rgb, ev = tonemap(img, exposure=1.0)  # 0.25 * 2 = 0.5 -> sRGB 0.7354 -> 188
    assert ev == 1.0 and rgb.dtype == np.uint8
    assert int(rgb[0, 0, 0]) == round(255 * (1.055 * 0.5 ** (1 / 2.4) - 0.055))
    assert srgb(np.array([0.002]))[0] == pytest.approx(12.92 * 0.002)
    _, auto = tonemap(img)  # the log-average luminance goes to 0.18
    assert 0.25 * 2 ** auto == pytest.approx(0.18, rel=1e-5)
    bright = np.full((10, 10, 1), 0.1)
    bright[0, :2] = 1e4  # a small light source does not darken the scene to black
    assert 0.1 * 2 ** tonemap(bright)[1] > 0.05


def test_mean_image_figure_states_exposure(report_data):
    fig = mean_image_figure([report_data["pt"]], exposure=-1.0)
    assert "exposure -1.0 EV, sRGB" in fig.get_suptitle()


def test_outliers_are_best_median_worst_and_read_from_the_runs(report_data):
    d = report_data["mlt"]
    picks = outlier_runs(d)
    m = d.mse_per_run
    order = np.argsort(m, kind="stable")
    assert [i for _, i in picks] == [order[0], order[(len(m) - 1) // 2], order[-1]]
    y_ref = reference_plane(d)
    for _, i in picks:
        e = error_image(d, i, y_ref)
        # the error image is the one the descriptor measured: its mean square is m_n
        assert np.mean(e ** 2) == pytest.approx(m[i], rel=1e-9)
    fig = outlier_figure(d)
    titles = [ax.get_title() for ax in fig.axes if ax.images]
    assert titles[0].startswith("best: run") and titles[2].startswith("worst: run")
