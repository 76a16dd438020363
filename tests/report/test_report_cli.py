"""``lterror plot ese``, ``lterror plot mse-vs-n`` and ``lterror report`` from the command line."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from click.testing import CliRunner

from lterror.cli import main


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_plot_ese(report_data, tmp_path):
    d = report_data["descriptors_dir"]
    files = sorted(d.glob("*.json"))
    res = _run("plot", "ese", *files, "--out", tmp_path / "ese.svg")
    assert res.exit_code == 0, res.output
    root = ET.parse(tmp_path / "ese.svg").getroot()
    assert sum(1 for el in root.iter() if (el.get("id") or "").startswith("legend-label-")) == 2


def test_plot_ese_errors_are_messages_not_tracebacks(report_data, tmp_path):
    files = [report_data["descriptors_dir"] / f"{report_data['pt'].file_stem}.json",
             report_data["root"] / "other" / "small.json"]
    res = _run("plot", "ese", *files, "--out", tmp_path / "x.png")
    assert res.exit_code == 2 and "different analysis region sizes" in res.output
    assert "Traceback" not in res.output
    res = _run("plot", "ese", files[0], "--out", tmp_path / "x.gif")
    assert res.exit_code == 2 and "name the output .svg, .pdf or .png" in res.output


def test_plot_mse_vs_n_integrand(tmp_path):
    res = _run("plot", "mse-vs-n", "--integrand", "--runs", 200, "--samples", 100, "--out", tmp_path / "i.pdf")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "i.pdf").read_bytes().startswith(b"%PDF") and "N = 200" in res.output
    res = _run("plot", "mse-vs-n", "--out", tmp_path / "i.pdf")
    assert res.exit_code == 2 and "--integrand" in res.output


def test_report_command(study_dir, tmp_path):
    res = _run("report", study_dir, "--out", tmp_path / "rep")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "rep" / "index.html").is_file() and str(tmp_path / "rep" / "index.html") in res.output
