"""`lterror plot ese` / plot_ese(): refusal of descriptors that are not comparable (each of the four
kinds, API and CLI), and --ci, the interval of each ensemble-mean curve; the MSE-versus-N band."""

from __future__ import annotations

import dataclasses
import warnings
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from click.testing import CliRunner

from lterror.cli import main
from lterror.errors import InputError
from lterror.report import curves_from_runs, descriptor_curves, ese_figure, mse_vs_n_figure, palette, plot_ese
from lterror.report._style import plt

#: the four ways two descriptors may not be comparable, and what the message says of each
MISMATCH = {
    "error": (dict(error="relative"), ("error absolute", "error relative")),
    "reference": (dict(reference="mean"), ("reference a reference image", "reference mean of the runs")),
    "channel": (dict(channel="R"), ("channel Y", "channel R")),
    "region": (None, ("region center 64x64", "region full 64x64")),
}


def _other(d, kind):
    changes, _ = MISMATCH[kind]
    if changes is None:  # the same 64x64 pixels, analysed as the full image
        changes = dict(region={**d.region, "mode": "full"})
    v = dataclasses.replace(d, name="other <b>one</b>", channels={}, **changes)
    return v


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.mark.parametrize("kind", sorted(MISMATCH))
def test_plot_ese_refuses_descriptors_that_are_not_comparable(report_data, tmp_path, kind):
    pt = report_data["pt"]
    a, b = MISMATCH[kind][1]
    with pytest.raises(InputError, match=rf"'pt' \({a}\) and 'other <b>one</b>' \({b}\) cannot be compared"):
        plot_ese([pt, _other(pt, kind)], out=tmp_path / "x.svg")
    assert not (tmp_path / "x.svg").exists()


@pytest.mark.parametrize("kind", sorted(MISMATCH))
def test_plot_ese_command_refuses_descriptors_that_are_not_comparable(report_data, tmp_path, kind):
    pt = report_data["pt"]
    a = pt.save(tmp_path / "a")
    b = _other(pt, kind).save(tmp_path / "b")
    res = _run("plot", "ese", a, b, "--out", tmp_path / "x.svg")
    lines = res.output.strip().splitlines()
    assert res.exit_code == 2 and len(lines) == 1 and "Traceback" not in res.output, res.output
    # both files and both descriptors are named, with what differs and the remedy
    assert str(a) in lines[0] and str(b) in lines[0] and "'pt'" in lines[0] and "other <b>one</b>" in lines[0]
    assert "cannot be compared" in lines[0] and "analyse both the same way" in lines[0]
    assert all(what in lines[0] for what in MISMATCH[kind][1])
    assert not (tmp_path / "x.svg").exists()


def test_ci_band_is_the_interval_of_the_mean_in_the_algorithms_colour(report_data):
    ds = [report_data["pt"], report_data["mlt"]]
    colors = palette([d.name for d in ds])
    fig = ese_figure(ds, colors=colors, ci=True)
    bands = {c.get_gid(): c for c in fig.axes[0].collections}
    for i, d in enumerate(ds):
        band = bands[f"ese-ci-{i}"]
        low, high = d.ese_mean_ci95
        assert np.all(low <= d.ese_mean + 1e-12) and np.all(d.ese_mean <= high + 1e-12)
        # the band's outline passes through (f, low) and (f, high) at every frequency f
        verts = band.get_paths()[0].vertices
        for x, lo_, hi_ in zip(d.frequency, low, high):
            at = verts[np.isclose(verts[:, 0], x)]
            assert np.isclose(at[:, 1], lo_, rtol=1e-9).any() and np.isclose(at[:, 1], hi_, rtol=1e-9).any()
        np.testing.assert_allclose(band.get_facecolor()[0][:3], plt.matplotlib.colors.to_rgb(colors[d.name]))
        # thin: above the percentile bands, below the mean line
        assert band.get_zorder() < next(line for line in fig.axes[0].get_lines()
                                        if line.get_gid() == f"ese-mean-{i}").get_zorder()
    assert "95 % interval of the ensemble mean" in fig.axes[0].get_legend().get_title().get_text()
    plt.close(fig)
    plain = ese_figure(ds)
    assert not any((c.get_gid() or "").startswith("ese-ci-") for c in plain.axes[0].collections)
    plt.close(plain)


def test_plot_ese_ci_from_the_command_line(report_data, tmp_path):
    a = report_data["pt"].save(tmp_path / "a")
    res = _run("plot", "ese", a, "--ci", "--out", tmp_path / "ese.svg")
    assert res.exit_code == 0, res.output
    ids = {el.get("id") for el in ET.parse(tmp_path / "ese.svg").getroot().iter()}
    assert {"ese-ci-0", "ese-mean-0"} <= ids


def test_ci_without_the_interval_in_the_descriptor_is_a_clear_message(report_data, tmp_path):
    old = dataclasses.replace(report_data["pt"], ese_mean_ci95=None, channels={})  # as before lterror had it
    path = old.save(tmp_path / "old")
    with pytest.raises(InputError, match=r"'pt': the descriptor has no ese_mean_ci95.*re-run `lterror analyze`"
                                         r".*without --ci"):
        plot_ese([old], out=tmp_path / "x.svg", ci=True)
    res = _run("plot", "ese", path, "--ci", "--out", tmp_path / "x.svg")
    lines = res.output.strip().splitlines()
    assert res.exit_code == 2 and len(lines) == 1 and str(path) in lines[0] and "ese_mean_ci95" in lines[0]
    assert "Traceback" not in res.output and not (tmp_path / "x.svg").exists()
    # without --ci the same descriptor plots as before
    assert _run("plot", "ese", path, "--out", tmp_path / "x.svg").exit_code == 0


def test_mse_vs_n_band_is_the_line_times_the_relative_mse_interval(report_data):
    d = report_data["mlt"]
    c = descriptor_curves(d)
    lo, hi = d.mse_ci95
    np.testing.assert_allclose(c.line_band, np.stack([c.line * lo / d.mse, c.line * hi / d.mse]), rtol=1e-12)
    assert np.all(c.line_band[0] < c.line) and np.all(c.line < c.line_band[1])
    fig = mse_vs_n_figure(c)
    band = next(coll for coll in fig.axes[0].collections if coll.get_gid() == "mse-line-band")
    ys = band.get_paths()[0].vertices[:, 1]
    assert ys.min() == pytest.approx(c.line_band[0].min()) and ys.max() == pytest.approx(c.line_band[1].max())
    assert "95 % interval of the N-run estimate" in [t.get_text() for t in fig.axes[0].get_legend().get_texts()][-1]
    plt.close(fig)


def test_mse_vs_n_band_of_few_runs_and_at_zero_draws_without_warnings():
    two = curves_from_runs([np.zeros((2, 2)), np.ones((2, 2))], None)
    for curves in (dataclasses.replace(two, line_band=np.stack([two.line * 0.5, two.line * 2.0])),
                   dataclasses.replace(two, line_band=np.stack([two.line * 0.0, two.line * 2.0]))):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            fig = mse_vs_n_figure(curves)
            fig.canvas.draw()
        lo, hi = fig.axes[0].get_ylim()
        assert 0 < lo < curves.line[0] < curves.line[0] * 2.0 <= hi
        assert any(c.get_gid() == "mse-line-band" for c in fig.axes[0].collections)
        plt.close(fig)
    # a lower end at 0 (the mse interval is clipped there) reaches the bottom of the axes
    many = curves_from_runs([np.full((2, 2), float(i % 3)) for i in range(6)], None)
    fig = mse_vs_n_figure(dataclasses.replace(many, line_band=np.stack([many.line * 0.0, many.line * 2.0])))
    lo, _ = fig.axes[0].get_ylim()
    assert 0 < lo <= many.proxy.min()
    plt.close(fig)
