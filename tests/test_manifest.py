"""The study manifest: schema, writing rules, readers, finding it from a run folder."""

from __future__ import annotations

import sqlite3

import pytest

from lterror.errors import StudyError
from lterror.manifest import Manifest, find_study_manifest


def _fill(root):
    m = Manifest(root, create=True)
    m.set_study(text="name = 'x'", identity={"a": 1}, runs=2, source=None,
                pairs=[{"scene": "Cornell Box", "algorithm": "PT 1", "folder": "runs/cornell-box/pt-1", "spp": 4},
                       {"scene": "Cornell Box", "algorithm": "ld", "folder": "runs/cornell-box/ld", "spp": 4}])
    for idx, seed in enumerate((11, 12)):
        m.record_run(scene="Cornell Box", algorithm="PT 1", idx=idx, seed=seed, spp=4, seconds=0.5 + idx,
                     path=f"runs/cornell-box/pt-1/{idx:05d}_seed{seed}.exr", status="done", threads=1,
                     cpu_seconds=0.4, extra={"variant": "scalar_rgb"})
    m.record_run(scene="Cornell Box", algorithm="ld", idx=0, seed=21, path="runs/cornell-box/ld/00000_seed21.exr",
                 status="failed", error="boom")
    return m


def test_rows_pairs_and_filters(tmp_path):
    m = _fill(tmp_path)
    assert m.pairs() == [("Cornell Box", "PT 1"), ("Cornell Box", "ld")]
    rows = m.runs(scene="Cornell Box", algorithm="PT 1")
    assert [(r["idx"], r["seed"], r["spp"], r["seconds"]) for r in rows] == [(0, 11, 4, 0.5), (1, 12, 4, 1.5)]
    assert rows[0]["extra"] == {"variant": "scalar_rgb"} and rows[0]["host"] and rows[0]["timestamp"]
    assert rows[0]["path"] == "runs/cornell-box/pt-1/00000_seed11.exr"
    # the folder names (slugs) select the same rows as the labels
    assert m.runs(scene="cornell-box", algorithm="pt-1") == rows
    assert m.runs(algorithm="ld") == []
    failed = m.runs(algorithm="ld", status="failed")
    assert failed[0]["error"] == "boom" and failed[0]["attempts"] == 1
    assert len(m.runs(status=None)) == 3
    assert m.folder("Cornell Box", "PT 1") == tmp_path / "runs" / "cornell-box" / "pt-1"
    assert m.study_text() == "name = 'x'"


def test_attempts_count_and_seed_is_fixed(tmp_path):
    m = _fill(tmp_path)
    kw = dict(scene="Cornell Box", algorithm="ld", idx=0, path="runs/cornell-box/ld/00000_seed21.exr")
    assert m.record_run(seed=21, status="failed", error="again", **kw) == 2
    assert m.record_run(seed=21, status="done", spp=4, seconds=1.0, **kw) == 3
    row = m.runs(algorithm="ld")[0]
    assert row["status"] == "done" and row["error"] is None and row["attempts"] == 3
    with pytest.raises(StudyError, match="seed 21, not 99"):
        m.record_run(seed=99, status="failed", **kw)
    # seeds are unique in the study, enforced by the schema too
    with pytest.raises(sqlite3.IntegrityError):
        m.record_run(scene="Cornell Box", algorithm="ld", idx=5, seed=11, path="x.exr", status="done")
    with pytest.raises(ValueError):
        m.record_run(seed=21, status="pending", **kw)


def test_wal_reader_beside_writer_and_find(tmp_path):
    m = _fill(tmp_path)
    assert m._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    reader = Manifest(tmp_path / "manifest.sqlite")
    assert len(reader.runs()) == 2
    m.record_run(scene="Cornell Box", algorithm="ld", idx=1, seed=22, path="p.exr", status="done")
    assert len(reader.runs()) == 3  # sees committed rows of the live writer
    deep = tmp_path / "runs" / "cornell-box" / "pt-1"
    deep.mkdir(parents=True)
    assert find_study_manifest(deep) == tmp_path / "manifest.sqlite"
    assert find_study_manifest(tmp_path) == tmp_path / "manifest.sqlite"
    m.save_calibration(scene="Cornell Box", algorithm="ld", target_seconds=0.5, spp=64, seconds=0.49,
                       measurements=[{"spp": 64, "seconds": 0.49}], workers=2, threads=1, renderer_version="v")
    assert reader.calibration("Cornell Box", "ld")["spp"] == 64
    assert reader.calibration("Cornell Box", "PT 1") is None


def test_missing_or_foreign_manifest(tmp_path):
    assert find_study_manifest(tmp_path) is None or find_study_manifest(tmp_path).parent != tmp_path
    with pytest.raises(StudyError, match="no study manifest.*lterror generate"):
        Manifest(tmp_path)
    (tmp_path / "manifest.sqlite").write_bytes(b"not a database at all" * 100)
    for create in (False, True):  # what is wrong, never "remove it": it may be the user's file
        with pytest.raises(StudyError, match="not a usable lterror manifest.*lterror leaves it as it is") as info:
            Manifest(tmp_path / "manifest.sqlite", create=create)
        assert "remove" not in str(info.value)
        assert ("choose another --out folder" in str(info.value)) == create
    assert (tmp_path / "manifest.sqlite").read_bytes() == b"not a database at all" * 100


def test_sizes_are_recorded_and_forgotten(tmp_path):
    m = _fill(tmp_path)
    kw = dict(scene="Cornell Box", algorithm="ld", idx=3, seed=23, path="runs/cornell-box/ld/00003_seed23.exr")
    m.record_run(status="done", spp=4, seconds=1.0, bytes=3670, **kw)
    assert m.runs(algorithm="ld")[0]["bytes"] == 3670
    m.forget_run("Cornell Box", "ld", 3, reason="x.exr: 100 bytes, but 3670 when it was written")
    (row,) = [r for r in m.runs(algorithm="ld", status="failed") if r["idx"] == 3]
    assert row["bytes"] is None and row["error"].endswith("when it was written")
    assert len(Manifest(tmp_path).runs(status=None)) == 4  # a reader sees the writer's rows


def test_reference_runs_are_kept_apart_from_the_runs(tmp_path):
    m = _fill(tmp_path)
    kw = dict(scene="Cornell Box", algorithm="PT 1", spp=1024, seconds=9.0, status="done")
    assert m.record_reference_run(idx=0, seed=31, path="references/cornell-box/00000_seed31.exr", bytes=10, **kw) == 1
    assert m.record_reference_run(idx=1, seed=32, path="references/cornell-box/00001_seed32.exr", **kw) == 1
    # not runs of any pair: runs() (what the analysis reads) does not return them
    assert len(m.runs(status=None)) == 3 and {r["seed"] for r in m.runs(status=None)} == {11, 12, 21}
    rows = m.reference_runs(scene="cornell-box")
    assert [(r["idx"], r["seed"], r["algorithm"], r["spp"], r["bytes"]) for r in rows] == [
        (0, 31, "PT 1", 1024, 10), (1, 32, "PT 1", 1024, None)]
    assert m.reference_runs(scene="other") == []
    # a seed is never shared by a run and a reference run, whichever comes second
    with pytest.raises(StudyError, match="seed 11 of reference run Cornell Box/2 is already the seed of a study run"):
        m.record_reference_run(idx=2, seed=11, path="x.exr", **kw)
    with pytest.raises(StudyError, match="seed 31 of run Cornell Box/ld/4 is already the seed of a reference run"):
        m.record_run(scene="Cornell Box", algorithm="ld", idx=4, seed=31, path="y.exr", status="done")
    with pytest.raises(StudyError, match="seed 31, not 33"):
        m.record_reference_run(idx=0, seed=33, path="x.exr", **kw)
    # failed, forgotten and retried like a run
    m.forget_reference_run("Cornell Box", 0, reason="x.exr: the file is missing")
    (row,) = m.reference_runs(status="failed")
    assert row["idx"] == 0 and row["bytes"] is None and "missing" in row["error"]
    assert m.record_reference_run(idx=0, seed=31, path="references/cornell-box/00000_seed31.exr", **kw) == 2
    # the tables of the references are merged: one the study no longer has stays recorded
    m.set_references({"Cornell Box": {"algorithm": "PT 1", "spp": 1024, "runs": 2}})
    m.set_references({"Other": {"algorithm": "ld", "spp": 64, "runs": 4}})
    assert set(m.references()) == {"Cornell Box", "Other"}
    m.set_scene_reference("Cornell Box", "references/cornell-box.exr")
    assert {p["reference"] for p in m.pair_info()} == {"references/cornell-box.exr"}
    m.close()
    reader = Manifest(tmp_path)
    assert len(reader.reference_runs()) == 2 and reader.references()["Other"]["spp"] == 64


def test_a_manifest_from_before_reference_runs_stays_readable(tmp_path):
    """Schema 2 (no reference_runs table): readers see no reference runs; a writer adds the table."""
    db = sqlite3.connect(tmp_path / "manifest.sqlite")
    db.executescript("""
CREATE TABLE runs (scene TEXT NOT NULL, algorithm TEXT NOT NULL, idx INTEGER NOT NULL, seed INTEGER NOT NULL,
    spp INTEGER, seconds REAL, path TEXT NOT NULL, status TEXT NOT NULL, renderer TEXT, renderer_version TEXT,
    host TEXT, timestamp TEXT, threads INTEGER, cpu_seconds REAL, error TEXT, attempts INTEGER NOT NULL DEFAULT 1,
    extra TEXT, scene_slug TEXT, algorithm_slug TEXT, bytes INTEGER, PRIMARY KEY (scene, algorithm, idx));
CREATE TABLE pairs (position INTEGER PRIMARY KEY, scene TEXT NOT NULL, algorithm TEXT NOT NULL,
    scene_slug TEXT NOT NULL, algorithm_slug TEXT NOT NULL, folder TEXT NOT NULL, renderer TEXT, spp INTEGER,
    target_seconds REAL, reference TEXT);
CREATE TABLE study (key TEXT PRIMARY KEY, value TEXT);
INSERT INTO runs (scene, algorithm, idx, seed, spp, seconds, path, status) VALUES ('c', 'pt', 0, 7, 4, 1.0,
    'runs/c/pt/00000_seed7.exr', 'done');
INSERT INTO study (key, value) VALUES ('schema', '2');
""")
    db.close()
    m = Manifest(tmp_path)
    assert [r["seed"] for r in m.runs()] == [7] and m.reference_runs() == [] and m.references() == {}
    m.close()
    w = Manifest(tmp_path, create=True)
    w.record_reference_run(scene="c", algorithm="pt", idx=0, seed=8, path="references/c/00000_seed8.exr",
                           status="done")
    assert [r["seed"] for r in w.reference_runs()] == [8] and w.study_value("schema") == "3"
    with pytest.raises(StudyError, match="already the seed of a study run"):
        w.record_reference_run(scene="c", algorithm="pt", idx=1, seed=7, path="x.exr", status="done")
    w.close()
