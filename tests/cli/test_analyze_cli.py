"""``lterror analyze`` on bad input: a clear message naming the file, a non-zero exit, no traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from lterror.cli import main
from lterror.io.images import write_exr

LTERROR = Path(sys.executable).with_name("lterror")


def _runs(folder: Path, n=4, size=(16, 16), spp=4, seconds=0.5, start=0, value=None):
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(start)
    for i in range(start, start + n):
        img = rng.uniform(0.5, 1.5, size=(*size, 3)).astype(np.float32) if value is None else value
        write_exr(folder / f"r{i:03d}_sampleBudget_{spp}_timeBudget_{seconds}.exr", img)
    return folder


def _fails(args, *match):
    res = CliRunner().invoke(main, [str(a) for a in args])
    assert res.exit_code != 0, res.output
    assert "Traceback" not in res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    for m in match:
        assert m in res.output, f"{m!r} not in {res.output!r}"
    return res.output


def test_console_script_reports_error_without_traceback(tmp_path):
    (tmp_path / "empty").mkdir()
    proc = subprocess.run([str(LTERROR), "analyze", str(tmp_path / "empty")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "no run images" in proc.stderr and str(tmp_path / "empty") in proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout


def test_empty_folder(tmp_path):
    (tmp_path / "e").mkdir()
    _fails(["analyze", tmp_path / "e"], "no run images in this folder")


def test_one_run_only(tmp_path):
    d = _runs(tmp_path / "r", n=1)
    _fails(["analyze", d], "only 1 run", "N >= 2")


def test_runs_of_different_sizes(tmp_path):
    d = _runs(tmp_path / "r", n=3)
    _runs(d, n=1, size=(16, 20), start=5)
    _fails(["analyze", d], "r005", "20x16", "same size")


def test_image_smaller_than_2x2(tmp_path):
    d = _runs(tmp_path / "r", n=3, size=(1, 5))
    _fails(["analyze", d], "smaller than 2x2")


def test_truncated_exr(tmp_path):
    d = _runs(tmp_path / "r", n=3)
    victim = sorted(d.glob("*.exr"))[1]
    victim.write_bytes(victim.read_bytes()[:100])
    _fails(["analyze", d], victim.name, "truncated or corrupt")


def test_exr_cut_short_in_its_pixel_data(tmp_path):
    # the bindings read the header, print a warning of their own and return a file of no parts;
    # the message says so, and the file is not decoded a second time (one warning, not two)
    d = _runs(tmp_path / "r", n=3, size=(64, 64))
    victim = sorted(d.glob("*.exr"))[1]
    data = victim.read_bytes()
    victim.write_bytes(data[:len(data) * 7 // 10])
    out = _fails(["analyze", d], victim.name, "read the header but not the pixel data", "truncated or corrupt",
                 "render it again")
    assert out.count("Warning:") <= 1, out
    # the command's stdout carries its own output alone: the bindings' warning goes to stderr
    res = subprocess.run([str(LTERROR), "analyze", str(d)], capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and res.stdout == "", res.stdout
    assert "read the header but not the pixel data" in res.stderr


def test_png(tmp_path):
    import cv2

    d = tmp_path / "png"
    d.mkdir()
    for i in range(3):
        cv2.imwrite(str(d / f"r{i}.png"), np.zeros((8, 8, 3), np.uint8))
    _fails(["analyze", d], "8-bit")
    _fails(["analyze", d / "r0.png", d / "r1.png", "--spp", "1", "--seconds", "1"], "r0.png", "tone-mapped")


def test_missing_metadata(tmp_path):
    d = tmp_path / "r"
    d.mkdir()
    for i in range(3):
        write_exr(d / f"run{i}.exr", np.ones((8, 8, 3), np.float32))
    _fails(["analyze", d], "run0.exr", "no sample budget", "manifest.csv", "--spp/--seconds")
    _fails(["analyze", d, "--spp", "4"], "no render time", "--spp/--seconds")


def test_conflicting_metadata(tmp_path):
    d = _runs(tmp_path / "r", n=3, spp=4)
    _fails(["analyze", d, "--spp", "8"], "spp is 4", "but 8", "--spp/--seconds")


def test_nonfinite_pixels_and_dropping_them(tmp_path):
    d = _runs(tmp_path / "r", n=4)
    bad = sorted(d.glob("*.exr"))[2]
    img = np.ones((16, 16, 3), np.float32)
    img[3, 4, 1] = np.nan
    img[5, 5] = np.inf
    write_exr(bad, img)
    _fails(["analyze", d], bad.name, "2 pixels are NaN or Inf", "--drop-nonfinite-runs")
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["analyze", str(d), "--drop-nonfinite-runs", "--out", str(out), "--name", "pt"])
    assert res.exit_code == 0, res.output
    meta = json.loads((out / "pt.json").read_text())
    assert meta["n"] == 3
    assert meta["dropped_runs"] == [{"path": str(bad), "nonfinite_pixels": 2}]
    assert str(bad) not in [r["path"] for r in meta["runs"]]


def test_reference_of_wrong_size(tmp_path):
    d = _runs(tmp_path / "r", n=3)
    write_exr(tmp_path / "ref.exr", np.ones((10, 16, 3), np.float32))
    _fails(["analyze", d, "--reference", tmp_path / "ref.exr"], "ref.exr", "16x10", "16x16")


def test_wrong_options(tmp_path):
    d = _runs(tmp_path / "r", n=3)
    _fails(["analyze", d, "--region", "corner"], "corner")
    _fails(["analyze", d, "--workers", "0"], "--workers")
    _fails(["analyze", tmp_path / "nope"], "nope", "no such file")


def test_unsafe_name_is_kept_in_json_and_slugified_for_the_file(tmp_path):
    d = _runs(tmp_path / "r", n=3)
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["analyze", str(d), "--out", str(out), "--name", "../PT <b>/x"])
    assert res.exit_code == 0, res.output
    (js,) = out.glob("*.json")
    assert js.parent == out and "/" not in js.stem and not js.stem.startswith(".")
    assert json.loads(js.read_text())["name"] == "../PT <b>/x"


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_a_full_stdout_is_one_message_without_a_made_up_file_name(tmp_path):
    """The summary written to a full device: the system's message and the remedy, exit status 2
    (an OSError without a file name once printed "lterror: error: lterror: No space left ...")."""
    runs = _runs(tmp_path / "runs")
    with open("/dev/full", "w") as full:
        res = subprocess.run([str(LTERROR), "analyze", str(runs), "--out", str(tmp_path / "out")], stdout=full,
                             stderr=subprocess.PIPE, text=True, timeout=300)
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip().splitlines()[-1] == ("lterror: error: No space left on device; free disk space or "
                                                   "choose another output folder")
    assert "Traceback" not in res.stderr
