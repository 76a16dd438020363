"""The report folder: the report writes, overwrites and removes only files it wrote itself (its
record, ``.lterror-report.json``), refuses a folder holding the user's files unless forced, and
says in one line why it cannot write somewhere."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from lterror.cli import main
from lterror.errors import InputError
from lterror.report import report
from lterror.report._output import RECORD_NAME

pytestmark = pytest.mark.usefixtures("quick_figures")


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _record(out: Path) -> dict:
    return json.loads((out / RECORD_NAME).read_text())


def _cli(*args):
    res = CliRunner().invoke(main, [str(a) for a in args])
    return res.exit_code, res.output


def _one_line_error(output: str) -> str:
    lines = [ln for ln in output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("lterror: error: ") and "Traceback" not in output, output
    return lines[0]


def test_folder_with_the_users_files_is_refused(small_folder, tmp_path):
    # the case: paper/figures/fig1.pdf was deleted by the report
    paper = tmp_path / "paper"
    (paper / "figures").mkdir(parents=True)
    (paper / "figures" / "fig1.pdf").write_text("x")
    before = _tree(paper)
    code, out = _cli("report", small_folder, "--out", paper)
    line = _one_line_error(out)
    assert code == 2 and "holds files lterror did not write" in line and "fig1.pdf" in line and "--force" in line
    assert _tree(paper) == before  # nothing written, nothing removed


def test_force_overwrites_only_the_reports_names_and_deletes_nothing(small_folder, tmp_path):
    paper = tmp_path / "paper"
    (paper / "figures").mkdir(parents=True)
    (paper / "figures" / "fig1.pdf").write_text("mine")
    (paper / "notes.txt").write_text("mine too")
    (paper / "index.html").write_text("my page")
    report(small_folder, out=paper, force=True)
    assert (paper / "figures" / "fig1.pdf").read_text() == "mine" and (paper / "notes.txt").read_text() == "mine too"
    assert "lterror" in (paper / "index.html").read_text()  # --force: the report's own name is overwritten
    files = _record(paper)["files"]
    assert "index.html" in files and "figures/fig1.pdf" not in files and "notes.txt" not in files
    # a later report needs no --force (the folder has a record) and still leaves the user's files alone
    report(small_folder, out=paper)
    assert (paper / "figures" / "fig1.pdf").read_text() == "mine" and (paper / "notes.txt").read_text() == "mine too"


def test_a_later_report_removes_only_files_it_wrote(report_data, small_folder, tmp_path):
    out = tmp_path / "rep"
    report(report_data["descriptors_dir"], out=out)
    first = _record(out)
    # the record lists exactly what the report wrote
    assert set(first["files"]) == set(_tree(out)) - {RECORD_NAME}
    scene_folder = next(f for f in first["folders"] if f.startswith("figures/00-"))
    (out / "figures" / "mine.pdf").write_text("mine")  # the user's files in the report's folders
    (out / "extra.txt").write_text("mine")
    report(small_folder, out=out)  # another scene: the first scene's figures are stale
    second = _record(out)
    assert all(not (out / f).exists() for f in set(first["files"]) - set(second["files"]))
    assert not (out / scene_folder).exists()  # a folder the report created, left empty: removed
    assert (out / "figures" / "mine.pdf").read_text() == "mine" and (out / "extra.txt").read_text() == "mine"
    assert set(second["files"]) == set(_tree(out)) - {RECORD_NAME, "figures/mine.pdf", "extra.txt"}


def test_the_users_file_at_a_name_the_report_writes_is_not_overwritten(small_folder, tmp_path):
    out = tmp_path / "rep"
    report(small_folder, out=out)
    ese = out / "figures" / "00-all-descriptors" / "ese.pdf"
    rec = _record(out)
    rec["files"].remove(ese.relative_to(out).as_posix())  # as if the user had put their own file there
    (out / RECORD_NAME).write_text(json.dumps(rec))
    ese.write_text("mine")
    with pytest.raises(InputError, match="files lterror did not write are where the report writes"):
        report(small_folder, out=out)
    assert ese.read_text() == "mine"
    report(small_folder, out=out, force=True)
    assert ese.read_text() != "mine"


@pytest.mark.slow
def test_an_interrupted_report_leaves_its_files_recorded(report_data, small_folder, tmp_path, monkeypatch):
    from lterror.report import images

    out = tmp_path / "rep"

    def fail(*_a, **_k):
        raise RuntimeError("interrupted")

    monkeypatch.setattr(images, "mean_image_figure", fail)
    with pytest.raises(RuntimeError):
        report(report_data["descriptors_dir"], out=out)
    written = set(_tree(out)) - {RECORD_NAME}
    assert any(f.endswith("ese.svg") for f in written) and written <= set(_record(out)["files"])
    monkeypatch.undo()
    report(small_folder, out=out)  # the interrupted report's figures are known, hence removed
    assert set(_tree(out)) - {RECORD_NAME} == set(_record(out)["files"])


def _legacy_report(folder: Path) -> None:
    """What an lterror before the record wrote into SOURCE/report."""
    (folder / "figures" / "00-old-scene").mkdir(parents=True)
    (folder / "index.html").write_text("<p>Written 2026 by lterror 0.1.0. Method: &ldquo;Quantifying the "
                                       "Error of Light Transport Algorithms&rdquo;</p>")
    (folder / "figures" / "00-old-scene" / "ese.svg").write_text("<svg/>")
    (folder / "figures" / "00-old-scene" / "mse-vs-n-01-pt.png").write_text("png")


def test_default_folder_of_an_earlier_lterror_is_written_into(small_folder):
    _legacy_report(small_folder / "report")
    index = report(small_folder)
    assert index == small_folder / "report" / "index.html" and "small" in index.read_text()
    # nothing of the earlier report was recorded, so nothing of it is deleted
    assert (small_folder / "report" / "figures" / "00-old-scene" / "ese.svg").read_text() == "<svg/>"


@pytest.mark.parametrize("spoil", ["user file", "not our page", "not the default"])
def test_an_earlier_lterror_report_is_recognised_strictly(small_folder, tmp_path, spoil):
    folder = small_folder / "report" if spoil != "not the default" else tmp_path / "elsewhere"
    _legacy_report(folder)
    if spoil == "user file":
        (folder / "figures" / "fig1.pdf").write_text("x")
    elif spoil == "not our page":
        (folder / "index.html").write_text("<p>my own page</p>")
    before = _tree(folder)
    with pytest.raises(InputError, match="holds files lterror did not write"):
        report(small_folder, out=None if spoil != "not the default" else folder)
    assert _tree(folder) == before


def test_out_that_is_a_file_or_not_writable(small_folder, tmp_path, readonly_dir):
    afile = tmp_path / "afile"
    afile.write_text("mine")
    code, out = _cli("report", small_folder, "--out", afile)
    assert code == 2 and "a file, not a folder" in _one_line_error(out) and afile.read_text() == "mine"
    code, out = _cli("report", small_folder, "--out", afile / "rep")
    assert code == 2 and "cannot write the report there" in _one_line_error(out)
    code, out = _cli("report", small_folder, "--out", readonly_dir / "rep")
    line = _one_line_error(out)
    assert code == 2 and "cannot write the report there" in line and "Read-only" in line, line


@pytest.mark.parametrize("where", ["figures", "figures/00-all-descriptors", "index.html"])
def test_a_file_or_folder_in_the_reports_place_is_refused_even_with_force(small_folder, tmp_path, where):
    out = tmp_path / "rep"
    report(small_folder, out=out)
    target = out / where
    shutil.rmtree(target) if target.is_dir() else target.unlink()
    if where == "index.html":
        target.mkdir()
    else:
        target.write_text("mine")
    before = _tree(out)
    for force in (False, True):
        code, text = _cli("report", small_folder, "--out", out, *(["--force"] if force else []))
        line = _one_line_error(text)
        assert code == 2 and str(target) in line and "choose another --out folder" in line
    assert _tree(out) == before


def test_the_record_never_leads_outside_the_report_folder(report_data, small_folder, tmp_path):
    out = tmp_path / "rep"
    report(report_data["descriptors_dir"], out=out)
    rec = _record(out)
    # a folder of the report replaced by a link to the user's folder: nothing there is removed
    elsewhere = tmp_path / "elsewhere"
    scene_folder = out / next(f for f in rec["folders"] if f.startswith("figures/00-"))
    shutil.copytree(scene_folder, elsewhere)
    shutil.rmtree(scene_folder)
    scene_folder.symlink_to(elsewhere, target_is_directory=True)
    before = _tree(elsewhere)
    report(small_folder, out=out)
    assert _tree(elsewhere) == before and scene_folder.is_symlink()
    # a hand-edited record naming a file outside: not trusted, so the folder is not taken as ours
    precious = tmp_path / "precious.txt"
    precious.write_text("mine")
    rec = _record(out)
    rec["files"].append("../precious.txt")
    (out / RECORD_NAME).write_text(json.dumps(rec))
    with pytest.warns(UserWarning, match="unreadable report record"), pytest.raises(InputError, match="--force"):
        report(small_folder, out=out)
    with pytest.warns(UserWarning, match="unreadable report record"):
        report(small_folder, out=out, force=True)
    assert precious.read_text() == "mine"
