"""The ESE plot: file content reflects the data (legend labels, the mean curve), region refusal."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from lterror.errors import InputError
from lterror.report import OKABE_ITO, ese_figure, palette, plot_ese
from lterror.report._style import save_figure

SVG = "{http://www.w3.org/2000/svg}"


def _by_id(root, gid):
    return next(el for el in root.iter() if el.get("id") == gid)


def _path_points(g) -> np.ndarray:
    d = next(g.iter(f"{SVG}path")).get("d")
    return np.array([float(v) for v in re.findall(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?", d)]).reshape(-1, 2)


def test_svg_legend_has_one_entry_per_algorithm_with_the_label(report_data, tmp_path):
    ds = [report_data["pt"], report_data["mlt"]]
    out = plot_ese(ds, out=tmp_path / "ese.svg")
    root = ET.parse(out).getroot()
    legend_ids = sorted(el.get("id") for el in root.iter() if (el.get("id") or "").startswith("legend-label-"))
    assert legend_ids == ["legend-label-0", "legend-label-1"]
    for i, d in enumerate(ds):
        text = "".join(next(_by_id(root, f"legend-label-{i}").iter(f"{SVG}text")).itertext())
        assert text == d.label  # exactly METHOD.md 3.12, markup and all, as text (ET unescapes)
    # the plot states N
    assert "N = 24 runs each" in "".join(_by_id(root, "legend-title").itertext())
    # the raw file escapes the markup in the name
    raw = out.read_text()
    assert "<script>" not in raw and "&lt;script&gt;" in raw


def test_svg_mean_curve_equals_the_descriptors(report_data, tmp_path):
    ds = [report_data["pt"], report_data["mlt"]]
    fig = ese_figure(ds)
    ax = fig.axes[0]
    (x0, x1), (y0, y1) = ax.get_xlim(), np.log10(ax.get_ylim())
    path = save_figure(fig, tmp_path / "ese.svg")
    root = ET.parse(path).getroot()
    frame = _path_points(_by_id(root, "ese-axes"))  # axes rectangle in file coordinates
    fx0, fx1 = frame[:, 0].min(), frame[:, 0].max()
    fy_top, fy_bottom = frame[:, 1].min(), frame[:, 1].max()
    for i, d in enumerate(ds):
        pts = _path_points(_by_id(root, f"ese-mean-{i}"))
        assert len(pts) == len(d.frequency)
        freq = x0 + (pts[:, 0] - fx0) / (fx1 - fx0) * (x1 - x0)
        value = 10 ** (y0 + (fy_bottom - pts[:, 1]) / (fy_bottom - fy_top) * (y1 - y0))
        # SVG coordinates carry 6 decimals of a point over a ~200 pt axis: ~1e-6 relative
        np.testing.assert_allclose(freq, d.frequency, atol=1e-5)
        np.testing.assert_allclose(value, d.ese_mean, rtol=1e-4)


def test_colours_are_fixed_per_algorithm(report_data, tmp_path):
    ds = [report_data["pt"], report_data["mlt"]]
    colors = palette([report_data["mlt"].name, report_data["pt"].name])
    assert colors == {report_data["mlt"].name: OKABE_ITO[0], report_data["pt"].name: OKABE_ITO[1]}
    root = ET.parse(plot_ese(ds, out=tmp_path / "ese.svg", colors=colors)).getroot()
    for i, d in enumerate(ds):
        style = next(_by_id(root, f"ese-mean-{i}").iter(f"{SVG}path")).get("style")
        assert f"stroke: {colors[d.name].lower()}" in style


def test_bands_are_drawn_and_empty_groups_skipped(report_data):
    d = report_data["small"]  # N = 12: every group has runs
    fig = ese_figure([d])
    gids = {c.get_gid() for c in fig.axes[0].collections}
    assert gids == {"ese-tail-0", "ese-body-0", "ese-head-0"}


def test_different_region_sizes_are_refused(report_data, tmp_path):
    with pytest.raises(InputError, match=r"different analysis region sizes.*64x64.*32x32"):
        plot_ese([report_data["pt"], report_data["small"]], out=tmp_path / "x.svg")
    assert not (tmp_path / "x.svg").exists()


@pytest.mark.parametrize("suffix,magic", [(".pdf", b"%PDF"), (".png", b"\x89PNG")])
def test_pdf_and_png_by_suffix(report_data, tmp_path, suffix, magic):
    out = plot_ese([report_data["pt"]], out=tmp_path / f"ese{suffix}")
    assert out.read_bytes().startswith(magic)
    assert not list(tmp_path.glob(".*.partial"))


def test_bad_suffix_is_an_input_error(report_data, tmp_path):
    with pytest.raises(InputError, match=r"\.jpg.*\.svg, \.pdf or \.png"):
        plot_ese([report_data["pt"]], out=tmp_path / "ese.jpg")
