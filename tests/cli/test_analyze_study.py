"""generate and analyze chain with no flags: metadata comes from the study manifest."""

from __future__ import annotations

import json

from click.testing import CliRunner

import lterror
from lterror.cli import main
from lterror.manifest import Manifest
from lterror.naming import slugify


def test_analyze_one_pair_folder_reads_the_study_manifest(tiny_study, tmp_path):
    folder = tiny_study / "runs" / "cornell" / "pt"
    res = CliRunner().invoke(main, ["analyze", str(folder), "--out", str(tmp_path), "--name", "pt"])
    assert res.exit_code == 0, res.output
    meta = json.loads((tmp_path / "pt.json").read_text())
    rows = Manifest(tiny_study / "manifest.sqlite").runs(scene="cornell", algorithm="pt")
    assert meta["n"] == len(rows) == 8
    assert [(r["spp"], r["seconds"], r["seed"]) for r in meta["runs"]] == \
        [(r["spp"], r["seconds"], r["seed"]) for r in rows]


def test_analyze_whole_study(tiny_study, tmp_path):
    res = CliRunner().invoke(main, ["analyze", str(tiny_study), "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    names = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*.json"))
    pairs = Manifest(tiny_study / "manifest.sqlite").pairs()
    assert len(pairs) == 2 and names == sorted(f"{slugify(s)}/{slugify(a)}.json" for s, a in pairs)
    d = lterror.load(tmp_path / "cornell" / "pt.json")
    assert (d.scene, d.algorithm, d.name, d.n) == ("cornell", "pt", "pt", 8)
    assert "cornell" in res.output and f"descriptors written to {tmp_path}" in res.output
