"""MSE versus N: the test integrand's closed form, and the curves on real runs with the truth."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest
from scipy import integrate

from lterror.errors import InputError
from lterror.ensemble import luminance
from lterror.example import ExampleModel
from lterror.io.images import read_image
from lterror.report import curves_from_runs, descriptor_curves, integrand_curves, plot_mse_vs_n
from lterror.report.mse_vs_n import INTEGRAND_VALUE, INTEGRAND_VARIANCE, mse_vs_n_figure


def test_integrand_constants_match_quadrature():
    f = lambda u: 1.0 / (u + 1e-4)  # noqa: E731
    value = integrate.quad(f, 0, 1, points=[1e-3, 1e-2], limit=200)[0]
    second = integrate.quad(lambda u: f(u) ** 2, 0, 1, points=[1e-4, 1e-3, 1e-2], limit=200)[0]
    assert INTEGRAND_VALUE == pytest.approx(math.log(10001)) == pytest.approx(value, rel=1e-8)
    assert INTEGRAND_VARIANCE == pytest.approx(second - value ** 2, rel=1e-6)


def test_integrand_proxy_follows_the_closed_form(tmp_path):
    c = integrand_curves(runs=400, samples=2000, seed=3)
    assert c.k[0] == 2 and c.n == 400
    np.testing.assert_allclose(c.closed_form, INTEGRAND_VARIANCE / 2000 / c.k)
    np.testing.assert_allclose(c.line, c.proxy[-1] * 400 / c.k)
    # the sample variance of 400 heavy-tailed run means: its relative error is a few times
    # 1/sqrt(400); a factor 1.6 either way fails with probability well below 1e-3 for this seed
    # family (measured over seeds 1-200: range 0.78-1.33, mean 1.00, sd 0.094; 1.6 is > 5 sd)
    assert 1 / 1.6 < c.proxy[-1] / c.closed_form[-1] < 1.6
    out = plot_mse_vs_n(c, out=tmp_path / "i.svg")
    text = out.read_text()
    assert "closed form" in text and "N = 400" in text


def test_curves_equal_direct_computation():
    rng = np.random.default_rng(0)
    ref = rng.random((8, 8))
    runs = [ref + rng.normal(0, 0.3, ref.shape) for _ in range(10)]
    c = curves_from_runs(runs, ref)
    for k in (2, 5, 10):
        stack = np.stack(runs[:k])
        mean = stack.mean(axis=0)
        assert c.naive[k - 2] == pytest.approx(np.mean((mean - ref) ** 2), rel=1e-12)
        # METHOD.md section 4: Vhat = 1/(k (k-1) s^2) sum_n sum_pixels (Y_n - Ybar)^2
        vhat = np.sum((stack - mean) ** 2) / (k * (k - 1) * ref.size)
        assert c.proxy[k - 2] == pytest.approx(vhat, rel=1e-12)


def test_descriptor_curves_on_the_example_with_its_truth(report_data, tmp_path):
    d = report_data["pt"]
    c = descriptor_curves(d)  # the descriptor's own reference: the model's true mean
    assert c.n == d.n == 24
    model = ExampleModel(width=64, height=64, white=0.5, lowfreq=0.0)
    truth = model.luminance_variance(4.0).mean() / 24
    # Vhat_N estimates sigma^2/N from 24 x 4096 white-noise pixels: relative sd ~ 1/sqrt(24*4096/2);
    # 5 % is > 10 sd
    assert c.proxy[-1] == pytest.approx(truth, rel=0.05)
    ref = luminance(read_image(d.reference))
    first = luminance(read_image(d.runs[0]["path"]))
    second = luminance(read_image(d.runs[1]["path"]))
    assert c.naive[0] == pytest.approx(np.mean(((first + second) / 2 - ref) ** 2), rel=1e-9)
    assert plot_mse_vs_n(c, out=tmp_path / "m.png").stat().st_size > 1000


def test_descriptor_without_reference_is_refused(report_data):
    d = dataclasses.replace(report_data["pt"], reference="mean")
    with pytest.raises(InputError, match="without a reference.*--reference"):
        descriptor_curves(d)


def test_missing_run_file_names_the_run_and_what_needs_it(report_data, tmp_path):
    import copy

    from lterror.report._runs import error_image, reference_plane

    d = copy.deepcopy(report_data["pt"])
    d.runs[3]["path"] = str(tmp_path / "gone.exr")
    assert descriptor_curves(d).k[-1] == d.n  # stored by the analysis: no run is read
    d = dataclasses.replace(d, mse_vs_n_k=None)  # written before the curves were stored: runs are read
    with pytest.raises(InputError, match=r"gone\.exr: run 3 of 'pt' not found; MSE versus N needs the run files"):
        descriptor_curves(d)
    with pytest.raises(InputError, match=r"gone\.exr: run 3 .*the error image of a single run needs"):
        error_image(d, 3, reference_plane(d))
    # the runs that are there give E_n = (Y_n - Y_ref) sqrt(tau spp), as the analysis defines it
    y_ref = reference_plane(d)
    e = error_image(d, 0, y_ref)
    y0 = luminance(read_image(d.runs[0]["path"]).astype(np.float64))
    np.testing.assert_allclose(e, (y0 - y_ref) * np.sqrt(d.time_per_sample * d.runs[0]["spp"]), rtol=1e-12)
    assert np.mean(e * e) == pytest.approx(d.mse_per_run[0], rel=1e-9)


def test_proxy_only_without_a_reference_matches_the_curves_with_one(report_data):
    """The proxy curve needs no reference: reference-less it is the same numbers, without the naive one."""
    d = report_data["pt"]
    with_ref = descriptor_curves(d)
    d = dataclasses.replace(d, reference="mean")
    alone = descriptor_curves(d, proxy_only=True)
    assert alone.naive is None and "proxy only" in alone.title
    np.testing.assert_allclose(alone.proxy, with_ref.proxy, rtol=1e-12)
    fig = mse_vs_n_figure(alone)
    gids = {line.get_gid() for line in fig.axes[0].get_lines()}
    assert "mse-naive" not in gids and {"mse-proxy", "mse-line"} <= gids
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_mse_vs_n_of_two_runs_has_a_range_around_its_one_point():
    curves = curves_from_runs([np.zeros((2, 2)), np.ones((2, 2))], None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig = mse_vs_n_figure(curves)
    lo, hi = fig.axes[0].get_xlim()
    assert lo < 2 < hi
    assert fig.axes[0].get_lines()[0].get_marker() == "o"  # one point: drawn as a dot
    import matplotlib.pyplot as plt

    plt.close(fig)
