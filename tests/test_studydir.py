"""The study directory's layout has one owner (issue 11, part 2)."""

from __future__ import annotations

from lterror.manifest import Manifest, find_study_manifest
from lterror.naming import pair_path
from lterror.studydir import StudyDir


def test_layout_and_finding_the_study(tmp_path):
    study = StudyDir(tmp_path / "s")
    assert not study.is_study()
    with Manifest(study.root, create=True):
        pass
    study.runs.mkdir()
    assert study.is_study() and study.manifest_path == tmp_path / "s" / "manifest.sqlite"
    folder = study.run_folder("a scene", "b--c")
    assert folder == study.root / "runs" / pair_path("a scene", "b--c")
    assert Manifest.relative_folder("a scene", "b--c") == folder.relative_to(study.root).as_posix()
    folder.mkdir(parents=True)
    assert StudyDir.containing(folder) == study and find_study_manifest(folder) == study.manifest_path
    assert StudyDir.containing(tmp_path) is None
    assert (study.descriptors, study.report, study.references) == tuple(
        study.root / n for n in ("descriptors", "report", "references"))
