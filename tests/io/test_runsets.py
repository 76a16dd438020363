"""Run sets and their metadata sources."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import lterror
from lterror.errors import InputError
from lterror.io.images import write_exr
from lterror.io.runsets import Run, collect_run_paths, resolve_runs, write_runset_manifest


def _write(folder: Path, names):
    folder.mkdir(parents=True, exist_ok=True)
    for k, n in enumerate(names):  # distinct images: one image twice is refused as one run counted twice
        write_exr(folder / n, np.full((4, 4, 3), 1.0 + k, np.float32))
    return [folder / n for n in names]


def test_file_name_convention_anywhere_in_the_path(tmp_path):
    paths = _write(tmp_path / "alg_sampleBudget_16", ["a_timeBudget_2.5.exr", "b_timeBudget_3.exr"])
    runs = resolve_runs(paths)
    assert [(r.spp, r.seconds) for r in runs] == [(16, 2.5), (16, 3.0)]


def test_runs_in_path_order(tmp_path):
    _write(tmp_path, ["b.exr", "a.exr", "c.pfm.txt", "10.exr", "2.exr"])
    assert [p.name for p in collect_run_paths(tmp_path)] == ["10.exr", "2.exr", "a.exr", "b.exr"]


@pytest.mark.parametrize("kind", ["csv", "jsonl"])
def test_runset_manifest(tmp_path, kind):
    paths = _write(tmp_path, ["x.exr", "y.exr"])
    if kind == "csv":
        write_runset_manifest(tmp_path, [Run(paths[0], 4, 1.25, 7), Run(paths[1], 8, 2.5, 9)])
    else:
        (tmp_path / "manifest.jsonl").write_text(
            json.dumps({"path": "x.exr", "spp": 4, "seconds": 1.25, "seed": 7}) + "\n"
            + json.dumps({"path": str(paths[1]), "spp": 8, "seconds": 2.5, "seed": 9}) + "\n")
    runs = resolve_runs(paths)
    assert [(r.spp, r.seconds, r.seed) for r in runs] == [(4, 1.25, 7), (8, 2.5, 9)]


@pytest.mark.parametrize("text, found", [("garbage\n", "its first line is 'garbage'"),
                                         ("file,spp,seconds\nx.exr,4,1\n", "its first line is 'file,spp,seconds'"),
                                         ("", "it is empty")])
def test_a_manifest_without_a_path_column_is_named(tmp_path, text, found):
    # it used to give no rows, and the runs' missing spp was blamed on a manifest that was there
    paths = _write(tmp_path, ["x.exr", "y.exr"])
    (tmp_path / "manifest.csv").write_text(text)
    with pytest.raises(InputError, match=rf"manifest.csv: not a run manifest \({found}\); its first line must "
                                         r"name the columns path,spp,seconds"):
        resolve_runs(paths)


def test_a_run_the_manifest_leaves_out_is_named_with_the_manifest(tmp_path):
    paths = _write(tmp_path, ["x.exr", "y.exr", "z.exr"])
    write_runset_manifest(tmp_path, [Run(paths[1], 4, 1.0), Run(paths[2], 4, 1.0)])
    with pytest.raises(InputError, match=r"x.exr: no sample budget \(spp\) for this run; .*manifest.csv has no row "
                                         r"for it \(its rows name files such as y.exr\): add one row per run"):
        resolve_runs(paths)
    (tmp_path / "manifest.csv").write_text("path,spp,seconds\n")
    with pytest.raises(InputError, match=r"and 2 others; .*manifest.csv has no row for it \(it has no rows\)"):
        resolve_runs(paths)


def test_a_manifest_row_without_the_value_is_named(tmp_path):
    paths = _write(tmp_path, ["x.exr", "y.exr"])
    (tmp_path / "manifest.csv").write_text("path,spp,seconds\nx.exr,4,1.0\ny.exr,,1.0\n")
    with pytest.raises(InputError, match=r"y.exr: no sample budget \(spp\) for this run; its row in "
                                         r".*manifest.csv has no spp: fill in the spp column"):
        resolve_runs(paths)
    (run_x, run_y) = resolve_runs(paths, spp=4)
    assert (run_x.spp, run_y.spp) == (4, 4)


def test_sources_that_disagree(tmp_path):
    (p,) = _write(tmp_path, ["r_sampleBudget_4_timeBudget_1.0.exr"])
    write_runset_manifest(tmp_path, [Run(p, 4, 2.0)])
    with pytest.raises(InputError, match="seconds is 2 according to .*manifest.csv but 1 according to its file name"):
        resolve_runs([p])


def test_sources_that_agree_and_cli_values(tmp_path):
    (p,) = _write(tmp_path, ["r_sampleBudget_4.exr"])
    (run,) = resolve_runs([p], spp=4, seconds=0.5)
    assert (run.spp, run.seconds) == (4, 0.5)


def test_non_positive_budget(tmp_path):
    (p,) = _write(tmp_path, ["r_sampleBudget_0_timeBudget_1.exr"])
    with pytest.raises(InputError, match="spp must be a positive number"):
        resolve_runs([p])


def test_reference_inside_the_run_folder_is_not_a_run(tmp_path):
    _write(tmp_path, ["a_sampleBudget_1_timeBudget_1.exr", "b_sampleBudget_1_timeBudget_1.exr",
                      "c_sampleBudget_1_timeBudget_1.exr"])
    write_exr(tmp_path / "ref.exr", np.ones((4, 4, 3), np.float32))
    d = lterror.analyze(tmp_path, reference=tmp_path / "ref.exr")
    assert d.n == 3 and d.reference.endswith("ref.exr")


def test_a_link_to_the_reference_among_the_runs_is_not_a_run(tmp_path):
    # the folder listing resolves plain files from its entries without a stat; a link is still
    # resolved, so a link to the reference (or the reference through a linked folder) is excluded
    runs = tmp_path / "runs"
    _write(runs, ["a_sampleBudget_1_timeBudget_1.exr", "b_sampleBudget_1_timeBudget_1.exr"])
    write_exr(tmp_path / "ref.exr", np.ones((4, 4, 3), np.float32))
    (runs / "c_sampleBudget_1_timeBudget_1.exr").symlink_to(tmp_path / "ref.exr")
    assert [p.name for p in collect_run_paths(runs, exclude=[tmp_path / "ref.exr"])] == [
        "a_sampleBudget_1_timeBudget_1.exr", "b_sampleBudget_1_timeBudget_1.exr"]
    (tmp_path / "linked").symlink_to(runs, target_is_directory=True)
    assert len(collect_run_paths(tmp_path / "linked", exclude=[runs / "c_sampleBudget_1_timeBudget_1.exr"])) == 2
