"""``lterror plot ese``, ``lterror plot mse-vs-n`` and ``lterror report`` from the command line."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest
from click.testing import CliRunner

from lterror.cli import main


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_plot_ese(report_data, tmp_path):
    d = report_data["descriptors_dir"]
    files = sorted(d.rglob("*.json"))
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


def test_plot_mse_vs_n_proxy_only_without_a_reference(report_data, tmp_path, monkeypatch):
    import json

    # a reference-less copy of a descriptor: the same runs, reference "mean"
    src = report_data["descriptors_dir"] / f"{report_data['pt'].file_stem}.json"
    meta = json.loads(src.read_text())
    meta["reference"] = "mean"
    (tmp_path / "d.json").write_text(json.dumps(meta))
    (tmp_path / "d.npz").write_bytes(src.with_suffix(".npz").read_bytes())
    res = _run("plot", "mse-vs-n", tmp_path / "d.json", "--out", tmp_path / "m.svg")
    assert res.exit_code == 2 and "--proxy-only" in res.output and "Traceback" not in res.output
    res = _run("plot", "mse-vs-n", tmp_path / "d.json", "--proxy-only", "--out", tmp_path / "m.svg")
    assert res.exit_code == 0, res.output
    ids = {el.get("id") for el in ET.parse(tmp_path / "m.svg").getroot().iter()}
    assert "mse-proxy" in ids and "mse-naive" not in ids, sorted(i for i in ids if i and i.startswith("mse"))
    res = _run("plot", "mse-vs-n", "--integrand", "--proxy-only", "--out", tmp_path / "i.pdf")
    assert res.exit_code == 2 and "takes no DESCRIPTOR" in res.output


@pytest.mark.slow
def test_report_command(study_dir, tmp_path):
    res = _run("report", study_dir, "--out", tmp_path / "rep")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "rep" / "index.html").is_file() and str(tmp_path / "rep" / "index.html") in res.output
