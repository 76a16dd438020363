"""Issue 10, the analysis side: nothing counted twice, nothing overwritten, nothing half-written,
and a one-line message (exit 2, no traceback) wherever a bad input used to raise.

The ensembles are the synthetic example model at 16x16 (milliseconds each); the study is a real
manifest written through :class:`lterror.manifest.Manifest`, as the runner writes it.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import lterror
from lterror.cli import main
from lterror.errors import InputError, LterrorWarning
from lterror.example import ExampleModel, write_example
from lterror.io.images import read_image, write_exr
from lterror.manifest import Manifest

MODEL = ExampleModel(width=16, height=16)


def _cli(*args):
    res = CliRunner().invoke(main, [str(a) for a in args])
    assert "Traceback" not in res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    return res


def _fails(*args, match=()):
    res = _cli(*args)
    assert res.exit_code == 2, res.output
    # one message: ours, or click's usage error
    assert sum(ln.startswith(("lterror: error:", "Error:")) for ln in res.output.splitlines()) == 1, res.output
    for m in match:
        assert m in res.output, f"{m!r} not in {res.output!r}"
    return res.output


@pytest.fixture(scope="module")
def example(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("example")
    write_example(root, runs=6, spp=4, seed=3, model=MODEL)
    return root


# -- item 3: the same run counted twice -------------------------------------------------------

def test_one_file_given_twice_is_refused(example):
    run = sorted((example / "runs").glob("*.exr"))[0]
    _fails("analyze", run, run, match=[run.name, "given twice", "counted once"])


def test_one_folder_given_twice_is_refused(example):
    _fails("analyze", example / "runs", example / "runs", match=["given twice"])


def _three_runs(example: Path, tmp_path: Path) -> tuple[list[Path], Path]:
    """The example's runs, and a folder holding copies of the first three (without a manifest)."""
    runs = sorted((example / "runs").glob("*.exr"))
    folder = tmp_path / "runs"
    folder.mkdir()
    for r in runs[:3]:
        shutil.copy(r, folder / r.name)
    return runs, folder


def test_a_symlink_to_a_run_is_the_same_run(example, tmp_path):
    runs, folder = _three_runs(example, tmp_path)
    (folder / "zz_link.exr").symlink_to(folder / runs[0].name)
    out = _fails("analyze", folder, "--spp", 4, "--seconds", 0.2, match=["zz_link.exr", "the same file"])
    assert runs[0].name in out


def test_a_copied_run_is_refused_by_its_content(example, tmp_path):
    runs, folder = _three_runs(example, tmp_path)
    shutil.copy(runs[1], folder / "zz_copy.exr")
    _fails("analyze", folder, "--spp", 4, "--seconds", 0.2, match=["zz_copy.exr", runs[1].name, "same image"])


def test_identical_arrays_are_refused_and_distinct_ones_pass():
    rng = np.random.default_rng(0)
    a, b = rng.uniform(0.5, 1.5, (2, 8, 8))
    with pytest.raises(InputError, match="same image"):
        lterror.analyze([a, b, a], spp=1, seconds=1)
    assert lterror.analyze([a, b], spp=1, seconds=1).n == 2


def test_a_repeated_seed_in_the_manifest_is_refused(example, tmp_path):
    folder = Path(shutil.copytree(example / "runs", tmp_path / "runs"))
    lines = (folder / "manifest.csv").read_text().splitlines()
    first_seed = lines[1].split(",")[3]
    lines[2] = ",".join(lines[2].split(",")[:3] + [first_seed])
    (folder / "manifest.csv").write_text("\n".join(lines) + "\n")
    _fails("analyze", folder, match=[f"seed {first_seed}", lines[1].split(",")[0], lines[2].split(",")[0]])


# -- item 2: descriptor files never overwrite each other ---------------------------------------

def _desc(example, name, scene=None):
    d = lterror.analyze(example / "runs", reference=example / "reference.exr", name=name)
    return d.labelled(scene=scene, algorithm=name) if scene else d


def test_names_whose_flat_stems_collided_get_their_own_files(example, tmp_path):
    """``???`` / ``!!!`` and scenes ``a``, ``a--b`` x algorithms ``c``, ``b--c`` used to share files."""
    written = []
    for scene, alg in [("cornell", "???"), ("cornell", "!!!"), ("a", "c"), ("a", "b--c"), ("a--b", "c"),
                       ("a--b", "b--c")]:
        written.append(_desc(example, alg, scene).save(tmp_path))
    assert len(set(written)) == 6
    back = {(d.scene, d.algorithm) for d in map(lterror.load, written)}
    assert back == {("cornell", "???"), ("cornell", "!!!"), ("a", "c"), ("a", "b--c"), ("a--b", "c"),
                    ("a--b", "b--c")}


def test_a_descriptor_of_another_ensemble_is_never_overwritten(example, tmp_path):
    first = _desc(example, "PT").save(tmp_path)
    before = first.read_bytes()
    with pytest.raises(InputError, match="would overwrite it"):
        _desc(example, "pt").save(tmp_path)  # same slug, another name
    assert first.read_bytes() == before
    assert _desc(example, "PT").save(tmp_path) == first  # the same ensemble again: an update


def test_a_file_that_is_not_a_descriptor_is_never_overwritten(example, tmp_path):
    (tmp_path / "pt.json").write_text('{"my": "notes"}')
    _fails("analyze", example / "runs", "--name", "pt", "--out", tmp_path, match=["pt.json", "not an lterror"])
    assert (tmp_path / "pt.json").read_text() == '{"my": "notes"}'
    (tmp_path / "pt.json").unlink()
    (tmp_path / "pt.npz").write_bytes(b"my data")
    _fails("analyze", example / "runs", "--name", "pt", "--out", tmp_path, match=["pt.npz", "not an lterror"])
    assert (tmp_path / "pt.npz").read_bytes() == b"my data"


# -- item 7: a non-finite reference; the JSON is the commit record ------------------------------

def test_a_reference_with_nan_pixels_is_refused_and_nothing_is_written(example, tmp_path):
    ref = read_image(example / "reference.exr")
    ref[2, 3, 1] = np.nan
    write_exr(tmp_path / "nan.exr", ref)
    out = tmp_path / "out"
    _fails("analyze", example / "runs", "--reference", tmp_path / "nan.exr", "--out", out,
           match=["nan.exr", "1 pixels of the reference are NaN or Inf"])
    assert not out.exists() or not any(out.iterdir())


def test_a_descriptor_asked_for_by_its_name_points_to_its_file(example, tmp_path):
    # --name "PT <1>" is saved as pt-1.json: asking for "PT <1>" names the file it was saved as
    path = _desc(example, "PT <1>").save(tmp_path)
    assert path.name == "pt-1.json"
    with pytest.raises(InputError, match=r"PT <1>.json: descriptor file missing; .*it was saved under its name's file "
                                         r"name: use .*pt-1.json"):
        lterror.load(tmp_path / "PT <1>.json")
    with pytest.raises(InputError, match=r"other.json: descriptor file missing; .*write it again with `lterror analyze`"):
        lterror.load(tmp_path / "other")


def test_an_npz_without_its_json_is_refused_and_the_next_save_replaces_it(example, tmp_path):
    path = _desc(example, "pt").save(tmp_path)
    other = lterror.analyze(example / "runs", name="other").save(tmp_path / "other")  # reference-less
    # a save interrupted between the NPZ's rename and the JSON's: the new NPZ beside the old JSON
    shutil.copy(other.with_suffix(".npz"), path.with_suffix(".npz"))
    with pytest.raises(InputError, match="does not match pt.json"):
        lterror.load(path)
    path.unlink()  # an orphan NPZ without any JSON
    with pytest.raises(InputError, match="descriptor file missing"):
        lterror.load(path.with_suffix(".npz"))
    assert lterror.load(_desc(example, "pt").save(tmp_path)).name == "pt"


# -- item 8: damaged or edited descriptors, bad folders, bad options ---------------------------

@pytest.fixture
def saved(example, tmp_path) -> Path:
    return _desc(example, "pt").save(tmp_path / "d")


def test_truncated_npz(saved):
    data = saved.with_suffix(".npz").read_bytes()
    saved.with_suffix(".npz").write_bytes(data[: len(data) // 2])
    _fails("plot", "ese", saved, "--out", saved.parent / "f.png", match=["pt.npz", "truncated or corrupt"])


def test_zero_byte_npz(saved):
    saved.with_suffix(".npz").write_bytes(b"")
    _fails("plot", "ese", saved, "--out", saved.parent / "f.png", match=["pt.npz"])


@pytest.mark.parametrize("edit, match", [
    (lambda m: m.pop("mse_ci95"), "no mse_ci95"),
    (lambda m: m.update(format_version=999), "format 999, newer than"),
    (lambda m: m.update(mse=float("nan")), "mse = nan is not a finite number"),
    (lambda m: m.update(mse=1.5), "differs from the NPZ"),
    (lambda m: m.update(mse_ci95=[0, None]), "mse_ci95"),
])
def test_hand_edited_json(saved, edit, match):
    meta = json.loads(saved.read_text())
    edit(meta)
    saved.write_text(json.dumps(meta))  # json.dumps writes NaN as the JSON extension NaN
    _fails("plot", "ese", saved, "--out", saved.parent / "f.png", match=[saved.name, match])


def test_out_that_is_a_file_and_a_missing_cache_dir(example, tmp_path):
    (tmp_path / "afile").write_text("x")
    _fails("analyze", example / "runs", "--out", tmp_path / "afile", match=["afile", "is a file, not a folder"])
    assert (tmp_path / "afile").read_text() == "x"
    _fails("analyze", example / "runs", "--cache-dir", tmp_path / "nope", match=["nope", "does not exist"])


def test_a_reference_that_is_a_folder(example):
    _fails("analyze", example / "runs", "--reference", example, match=[str(example), "is a folder"])


def test_example_refuses_a_negative_seed_and_a_folder_of_other_files(tmp_path):
    _fails("example", tmp_path / "e", "--seed", "-1", match=["--seed"])
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "reference.exr").write_text("my reference")
    _fails("example", tmp_path / "mine", "--runs", 2, "--size", "8x8", match=["not an lterror example"])
    assert (tmp_path / "mine" / "reference.exr").read_text() == "my reference"
    assert _cli("example", tmp_path / "e", "--runs", 2, "--size", "8x8").exit_code == 0
    assert _cli("example", tmp_path / "e", "--runs", 2, "--size", "8x8").exit_code == 0  # over itself


def test_out_on_a_read_only_file_system(example, readonly_dir):
    _fails("analyze", example / "runs", "--out", readonly_dir / "d", match=[str(readonly_dir), "writable"])


# -- item 11: quiet gaps in a study's analysis -------------------------------------------------

def _study(root: Path, example: Path, *, done: dict[str, int], runs: int = 6) -> Path:
    """A study directory whose manifest lists ``done[algorithm]`` finished example runs per pair."""
    study = root / "study"
    src = sorted((example / "runs").glob("*.exr"))
    rows = {r["path"]: r for r in json.loads(json.dumps(lterror.analyze(example / "runs").runs))}
    with Manifest(study, create=True) as m:
        pairs = [{"scene": "box", "algorithm": a, "folder": m.relative_folder("box", a), "spp": 4} for a in done]
        m.set_study(text="", identity={}, runs=runs, source=None, pairs=pairs)
        for p, (alg, k) in enumerate(done.items()):
            folder = m.folder("box", alg)
            folder.mkdir(parents=True)
            for i in range(k):
                target = folder / src[i].name
                shutil.copy(src[i], target)
                meta = rows[str(src[i])]
                m.record_run(scene="box", algorithm=alg, idx=i, seed=p * 1000 + i, status="done", spp=4,
                             seconds=meta["seconds"], path=target.relative_to(study).as_posix())
    return study


def test_a_pair_without_runs_is_left_out_with_its_name(example, tmp_path):
    study = _study(tmp_path, example, done={"pt": 6, "mlt": 0, "bdpt": 1})
    with pytest.warns(LterrorWarning, match=r"left out.*box/mlt \(0 finished runs\).*box/bdpt \(1 finished run\)"):
        ds = lterror.analysis.analyze_study(study)
    assert [d.algorithm for d in ds] == ["pt"]
    res = _cli("analyze", study)
    assert res.exit_code == 0 and "lterror: warning: left out" in res.output and "box/mlt" in res.output


def test_a_study_still_being_generated_says_how_many_runs_are_done(example, tmp_path):
    study = _study(tmp_path, example, done={"pt": 2}, runs=8)
    res = _cli("analyze", study)
    assert res.exit_code == 0, res.output
    assert "lterror: warning: box/pt: 2 of 8 runs are finished" in res.output


def test_a_study_with_no_pair_of_two_runs_is_refused(example, tmp_path):
    study = _study(tmp_path, example, done={"pt": 1})
    _fails("analyze", study, match=["manifest.sqlite", "two finished runs"])


def test_descriptors_of_the_flat_naming_are_replaced_not_doubled(example, tmp_path):
    study = _study(tmp_path, example, done={"pt": 6})
    [desc] = lterror.analysis.analyze_study(study)
    legacy = desc.save(study / "descriptors", stem="box--pt")  # as lterror 0.1 named it
    foreign = study / "descriptors" / "box--mlt.json"
    foreign.write_text('{"mine": 1}')
    lterror.analysis.analyze_study(study)
    assert not legacy.exists() and not legacy.with_suffix(".npz").exists()
    assert foreign.read_text() == '{"mine": 1}'
    assert (study / "descriptors" / "box" / "pt.json").is_file()


def test_a_descriptor_saved_with_the_npz_hash_still_loads_and_is_checked(saved):
    """Descriptors of before the commit token pair their files by the NPZ's SHA-256: they load,
    and a replaced NPZ is still refused."""
    import hashlib

    npz = saved.with_suffix(".npz")
    meta = json.loads(saved.read_text())
    del meta["npz_token"]
    meta["npz_sha256"] = hashlib.sha256(npz.read_bytes()).hexdigest()
    saved.write_text(json.dumps(meta))
    assert lterror.load(saved).n == json.loads(saved.read_text())["n"]
    meta["npz_sha256"] = "0" * 64
    saved.write_text(json.dumps(meta))
    with pytest.raises(InputError, match="does not match pt.json"):
        lterror.load(saved)


@pytest.mark.parametrize("suffix", [".png", ".svg", ".pdf"])
def test_a_figure_replaces_only_a_figure_lterror_wrote(saved, suffix):
    """`--out FILE` of a figure command: lterror's own figure (its metadata's mark) is replaced,
    a file of the user's at that name is refused and left as it was."""
    out = saved.parent / f"ese{suffix}"
    for _ in range(2):
        assert _cli("plot", "ese", saved, "--out", out).exit_code == 0
    mine = saved.parent / f"mine{suffix}"
    mine.write_bytes(b"the user's own picture")
    _fails("plot", "ese", saved, "--out", mine, match=[mine.name, "is not a figure lterror wrote"])
    assert mine.read_bytes() == b"the user's own picture"
