"""References lterror renders itself: ``[[scene]] reference = { algorithm, spp, runs }``.

Parsing (every mistake one message naming ``scene[i].reference.<key>`` and the allowed values);
generating (the M reference runs beside the N runs per pair, their own seeds, not runs of any
pair); the mean, the variance of the mean and the record, against a float64 recomputation from
the reference runs' EXRs; resume (nothing rendered twice, also after a SIGKILL during the
reference runs; missing outputs written again; a changed table refused); retries with the same
seed, the reference's timeout; and ``analyze_study`` against the result.

The renderer is a small Python script (``python -S``, no numpy: it starts fast) writing an 8x6 PFM
of noise from its seed, with a per-pixel mean, so that the mean and variance are checked pixel by
pixel. The kill test does not rely on timing: the script lets exactly two high-budget renders pass
until the test opens a gate, so the study is killed with exactly two reference runs done.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import lterror.study
from lterror.analysis import analyze_study
from lterror.ensemble import luminance
from lterror.errors import StudyError
from lterror.io import read_image
from lterror.manifest import Manifest
from lterror.runner import derive_seed, generate, reference_seed
from lterror.study import MAX_PAIRS, MAX_REFERENCE_RUNS, parse_study, reference_options
from study_checks import LTERROR

W, H = 8, 6
REF_SPP = 64

RENDERER = r"""
import os, random, struct, sys, time
seed, spp, out = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
here = os.getcwd()
with open(os.path.join(here, "seeds.log"), "a") as fh:
    fh.write(f"{seed} {spp}\n")
fail_once = os.path.join(here, "fail-once")
if os.path.exists(fail_once) and str(seed) in open(fail_once).read().split():
    marker = os.path.join(here, f"failed-{seed}")
    if not os.path.exists(marker):
        open(marker, "w").close()
        sys.exit(f"the first attempt of seed {seed} fails")
if spp >= 64 and os.path.exists(os.path.join(here, "hang")):
    time.sleep(600)
if spp >= 64 and os.path.exists(os.path.join(here, "gated")):
    # two high-budget renders pass; the others wait until the test opens the gate
    for k in range(2):
        try:
            os.close(os.open(os.path.join(here, f"token{k}"), os.O_CREAT | os.O_EXCL | os.O_WRONLY))
            break
        except FileExistsError:
            pass
    else:
        deadline = time.monotonic() + 300
        while not os.path.exists(os.path.join(here, "gate")):
            if time.monotonic() > deadline:
                sys.exit("the gate never opened")
            time.sleep(0.05)
rng = random.Random(seed)
sigma = spp ** -0.5
values = [0.25 + 0.1 * c + 0.01 * i + rng.gauss(0.0, sigma) for i in range(8 * 6) for c in range(3)]
with open(out, "wb") as fh:
    fh.write(b"PF\n8 6\n-1.0\n" + struct.pack("<144f", *values))
"""


def _study_text(*, reference: str | None = 'reference = { algorithm = "pt", spp = 64, runs = 5 }',
                plain_reference: str = "", runs: int = 3, timeout: str = "", retries: int = 2) -> str:
    command = json.dumps([sys.executable, "-S", "render.py", "{seed}", "{spp}", "{out}"])
    return f"""
name = "refs"
seed = 5
runs = {runs}
retries = {retries}
resolution = [{W}, {H}]
[[scene]]
name = "sc"
file = "scene.txt"
{reference or ""}
[[scene]]
name = "plain"
file = "scene.txt"
{plain_reference}
[[algorithm]]
name = "pt"
renderer = "command"
output = "pfm"
spp = 2
{timeout}
command = {command}
[[algorithm]]
name = "pt4"
renderer = "command"
output = "pfm"
spp = 4
command = {command}
"""


@pytest.fixture
def folder(tmp_path) -> Path:
    (tmp_path / "render.py").write_text(RENDERER)
    (tmp_path / "scene.txt").write_text("a scene file\n")
    return tmp_path


def _write(folder: Path, **kw) -> Path:
    toml = folder / "study.toml"
    toml.write_text(_study_text(**kw))
    return toml


def _logged(folder: Path) -> list[int]:
    log = folder / "seeds.log"
    return [int(line.split()[0]) for line in log.read_text().splitlines()] if log.is_file() else []


# -- parsing ----------------------------------------------------------------------------------

BAD = [
    # (the reference line, fragments the message must contain)
    ('reference = { algorithm = "nope", spp = 64, runs = 5 }',
     ["scene[0].reference.algorithm = 'nope'", "not an [[algorithm]]", "allowed values", "'pt', 'pt4'"]),
    ("reference = { spp = 64, runs = 5 }", ["scene[0].reference.algorithm is missing"]),
    ('reference = { algorithm = "", spp = 64, runs = 5 }', ["scene[0].reference.algorithm = ''", "non-empty"]),
    ('reference = { algorithm = "pt", runs = 5 }', ["scene[0].reference.spp is missing", ">= 1"]),
    ('reference = { algorithm = "pt", spp = 0, runs = 5 }', ["scene[0].reference.spp = 0", ">= 1", "<= 2147483647"]),
    ('reference = { algorithm = "pt", spp = 2147483648, runs = 5 }', ["scene[0].reference.spp = 2147483648",
                                                                       "<= 2147483647"]),
    ('reference = { algorithm = "pt", spp = 6.5, runs = 5 }', ["scene[0].reference.spp = 6.5", "integer"]),
    ('reference = { algorithm = "pt", spp = 64 }', ["scene[0].reference.runs is missing", ">= 2", "<= 4096"]),
    ('reference = { algorithm = "pt", spp = 64, runs = 1 }', ["scene[0].reference.runs = 1", ">= 2", "<= 4096",
                                                              "at least 2"]),
    ('reference = { algorithm = "pt", spp = 64, runs = 4097 }', ["scene[0].reference.runs = 4097", "<= 4096"]),
    ('reference = { algorithm = "pt", spp = 64, runs = true }', ["scene[0].reference.runs = True", "integer"]),
    ('reference = { algorithm = "pt", spp = 64, runs = "8" }', ["scene[0].reference.runs = '8'", "integer"]),
    ('reference = { algorithm = "pt", spp = 64, runs = 5, timeout = -1 }',
     ["scene[0].reference.timeout = -1", "positive number of seconds"]),
    ('reference = { algorithm = "pt", spp = 64, runs = 5, colour = 3 }',
     ["scene[0].reference.colour is not a known key", "algorithm, runs, spp, timeout"]),
    ("reference = 3", ["scene[0].reference = 3", "path string", "algorithm", "spp", "runs"]),
    ('reference = "nothere.exr"', ["scene[0].reference = 'nothere.exr'", "no such file"]),
]


@pytest.mark.parametrize("line,fragments", BAD, ids=[b[0][12:50] for b in BAD])
def test_a_bad_reference_table_is_one_clear_message(line, fragments, folder):
    toml = _write(folder, reference=line)
    with pytest.raises(StudyError) as info:
        lterror.study.load_study(toml)
    msg = str(info.value)
    assert str(toml) in msg
    for f in fragments:
        assert f in msg, (f, msg)


def test_a_reference_table_parses_and_is_not_part_of_the_identity(folder):
    s = lterror.study.load_study(_write(folder))
    ref = s.scenes[0].rendered_reference
    assert (ref.algorithm, ref.spp, ref.runs, ref.timeout) == ("pt", 64, 5, None)
    assert s.scenes[0].reference is None and s.scenes[1].rendered_reference is None
    assert s.references() == {"sc": {"algorithm": "pt", "spp": 64, "runs": 5}}
    # the table is compared on resume on its own (a larger `runs` may extend it); the identity,
    # which must not change at all, leaves references out
    other = lterror.study.load_study(_write(folder, reference='reference = { algorithm = "pt4", spp = 8, runs = 2 }'))
    assert other.identity() == s.identity() and other.references() != s.references()
    # the reference's runs use the algorithm's table with the reference's spp (and timeout)
    opts = reference_options(s.algorithms[0], ref)
    assert opts["spp"] == 64 and opts["command"] == s.algorithms[0].options["command"]
    timed = lterror.study.load_study(_write(folder, reference='reference = { algorithm = "pt", spp = 64, runs = 2, '
                                                              "timeout = 7 }", timeout="timeout = 60"))
    assert reference_options(timed.algorithms[0], timed.scenes[0].rendered_reference)["timeout"] == 7.0
    assert timed.algorithms[0].options["timeout"] == 60


def test_an_algorithm_with_a_time_budget_renders_the_reference_at_its_spp():
    s = parse_study("""
name = "t"
seed = 1
runs = 4
[[scene]]
name = "cornell"
reference = { algorithm = "pt", spp = 256, runs = 4 }
[[algorithm]]
name = "pt"
renderer = "mitsuba"
target_seconds = 0.5
""")
    opts = reference_options(s.algorithms[0], s.scenes[0].rendered_reference)
    assert opts["spp"] == 256 and "target_seconds" not in opts and s.algorithms[0].spp is None


def test_the_renderer_checks_the_reference_budget():
    """LuxCore's metropolis sampler refuses fewer than 4 spp: for the reference too, before anything renders."""
    study = """
name = "t"
seed = 1
runs = 4
[[scene]]
name = "cornell"
reference = {{ algorithm = "mlt", spp = {spp}, runs = 4 }}
[[algorithm]]
name = "mlt"
renderer = "luxcore"
sampler = "metropolis"
spp = 8
"""
    from lterror.render import get_backend

    try:  # not `import pyluxcore`: its package preloads a malloc that aborts a later Mitsuba (docs/luxcore.md)
        get_backend("luxcore").check_available()
    except Exception as exc:
        pytest.skip(f"LuxCore is not available: {exc}")
    with pytest.raises(StudyError) as info:
        parse_study(study.format(spp=2))
    msg = str(info.value)
    assert "scene[0].reference" in msg and "'mlt'" in msg and "spp = 2" in msg and "4" in msg
    assert parse_study(study.format(spp=16)).scenes[0].rendered_reference.spp == 16


def test_reference_seeds_need_room_in_the_seed_layout(folder, monkeypatch):
    toml = _write(folder, plain_reference='reference = { algorithm = "pt", spp = 64, runs = 2 }')
    assert lterror.study.load_study(toml).scenes[1].rendered_reference is not None
    # 2 scenes x 2 algorithms = 4 pairs: the reference of scene 1 takes block 4 + 1, beyond a layout of 5
    monkeypatch.setattr(lterror.study, "MAX_PAIRS", 5)
    with pytest.raises(StudyError, match=r"scene\[1\].reference: .*6 seed blocks, more than the 5"):
        lterror.study.load_study(toml)
    monkeypatch.setattr(lterror.study, "MAX_PAIRS", 6)
    assert lterror.study.load_study(toml).scenes[1].rendered_reference is not None
    # the last block the real layout allows is a valid one
    assert 0 <= derive_seed(5, MAX_PAIRS - 1, MAX_REFERENCE_RUNS - 1) < 2**31


def test_two_scenes_whose_reference_files_would_collide_are_refused(folder):
    text = _study_text().replace('name = "plain"', 'name = "sc.exr"\nreference = { algorithm = "pt", spp = 64, '
                                                   'runs = 2 }')
    with pytest.raises(StudyError, match=r"scene\[1\].reference: .*'sc.exr'.*'sc'.*references/sc.exr"):
        parse_study(text, source=folder / "study.toml")


# -- generating -------------------------------------------------------------------------------


def _expected(folder: Path, rows: list[dict]) -> dict[str, np.ndarray]:
    """The reference recomputed in float64 from its runs' EXRs, the textbook way."""
    stack = np.stack([read_image(folder / "out" / r["path"]).astype(np.float64) for r in rows])
    m = len(rows)
    lum = np.stack([luminance(x) for x in stack])
    return {"mean": stack.mean(axis=0), "variance": stack.var(axis=0, ddof=1) / m,
            "variance_y": lum.var(axis=0, ddof=1) / m}


def _check_reference(folder: Path, *, runs: int) -> dict:
    """The reference's files against a recomputation from the runs the manifest lists; its record."""
    out = folder / "out"
    m = Manifest(out)
    rows = m.reference_runs(scene="sc")
    pairs = m.pair_info()
    m.close()
    assert [r["idx"] for r in rows] == list(range(runs)) and all(r["status"] == "done" for r in rows)
    assert [r["seed"] for r in rows] == [reference_seed(5, 4, 0, i) for i in range(runs)]
    assert all(r["algorithm"] == "pt" and r["spp"] == REF_SPP for r in rows)
    assert [r["path"] for r in rows] == [f"references/sc/{i:05d}_seed{r['seed']}.exr" for i, r in enumerate(rows)]
    want = _expected(folder, rows)
    mean = read_image(out / "references" / "sc.exr")
    assert mean.dtype == np.float32 and mean.shape == (H, W, 3)
    np.testing.assert_allclose(mean, want["mean"], rtol=1e-7, atol=0)  # float32 of the float64 mean
    variance = np.load(out / "references" / "sc.variance.npy")
    assert variance.dtype == np.float64 and variance.shape == (H, W, 3)
    np.testing.assert_allclose(variance, want["variance"], rtol=1e-12, atol=0)
    variance_y = np.load(out / "references" / "sc.variance-Y.npy")
    assert variance_y.dtype == np.float64 and variance_y.shape == (H, W)
    np.testing.assert_allclose(variance_y, want["variance_y"], rtol=1e-12, atol=0)
    # the runs' noise is sigma^2 = 1 / spp per pixel: the variance of the mean is about 1 / (spp M)
    assert 0.2 < variance.mean() * REF_SPP * runs < 5
    meta = json.loads((out / "references" / "sc.json").read_text())
    assert {k: meta[k] for k in ("format", "format_version", "scene", "algorithm", "spp", "runs", "mean",
                                 "variance", "variance_luminance", "renderer")} == {
        "format": "lterror-reference", "format_version": 1, "scene": "sc", "algorithm": "pt", "spp": REF_SPP,
        "runs": runs, "mean": "sc.exr", "variance": "sc.variance.npy", "variance_luminance": "sc.variance-Y.npy",
        "renderer": "command"}
    assert meta["seeds"] == [r["seed"] for r in rows] and meta["seconds"] == [r["seconds"] for r in rows]
    assert meta["renderer_version"] == rows[0]["renderer_version"]
    # every pair of the scene is analysed against the mean; the other scene has no reference
    assert {(p["scene"], p["reference"]) for p in pairs} == {("sc", "references/sc.exr"), ("plain", None)}
    assert not list(out.rglob("*.partial"))
    return meta


def test_a_study_with_a_reference_renders_its_runs_apart_and_writes_mean_and_variance(folder):
    toml = _write(folder)
    out = folder / "out"
    fail = reference_seed(5, 4, 0, 1)
    (folder / "fail-once").write_text(f"{fail}\n")  # its first attempt fails: retried with the same seed
    summary = generate(toml, out=out, workers=2, progress=False)
    assert summary.ok and (summary.total, summary.done, summary.rendered) == (12, 12, 12)
    assert summary.references == [{"scene": "sc", "algorithm": "pt", "spp": REF_SPP, "runs": 5, "done": 5,
                                   "rendered": 5, "skipped": 0, "mean": "references/sc.exr", "written": True}]
    text = summary.format()
    assert "reference of sc: 5 runs at 64 spp" in text and "references/sc.exr" in text

    # N runs per pair, as before, with the pairs' seeds; the reference's runs are none of them
    m = Manifest(out)
    runs, refs = m.runs(status=None), m.reference_runs(status=None)
    m.close()
    assert len(runs) == 12 and all(r["status"] == "done" for r in runs)
    assert {(r["scene"], r["algorithm"], r["idx"], r["seed"]) for r in runs} == {
        (s, a, i, derive_seed(5, p, i)) for p, (s, a) in enumerate([("sc", "pt"), ("sc", "pt4"), ("plain", "pt"),
                                                                     ("plain", "pt4")]) for i in range(3)}
    assert len({r["seed"] for r in runs + refs}) == 17
    assert {r["path"] for r in runs} == {p.relative_to(out).as_posix() for p in (out / "runs").rglob("*.exr")}
    assert {r["path"] for r in refs} == {p.relative_to(out).as_posix()
                                         for p in (out / "references" / "sc").glob("*.exr")}
    retried = [r for r in refs if r["seed"] == fail]
    assert retried[0]["attempts"] == 2 and sorted(_logged(folder)).count(fail) == 2
    _check_reference(folder, runs=5)
    mean_before = (out / "references" / "sc.exr").read_bytes()

    # a resume renders nothing and leaves the reference as it is
    (folder / "seeds.log").unlink()
    again = generate(toml, out=out, workers=2, progress=False)
    assert again.ok and again.rendered == 0 and again.references[0]["rendered"] == 0
    assert again.references[0]["written"] is False and "up to date" in again.format()
    assert _logged(folder) == []
    # outputs lost: written again from the runs, without rendering
    (out / "references" / "sc.exr").unlink()
    (out / "references" / "sc.variance-Y.npy").unlink()
    rewritten = generate(toml, out=out, workers=2, progress=False)
    assert rewritten.ok and rewritten.references[0]["written"] is True and _logged(folder) == []
    assert (out / "references" / "sc.exr").read_bytes() == mean_before
    _check_reference(folder, runs=5)

    # analyze_study picks the mean up as the scene's reference (the pairs' `reference`)
    descriptors = analyze_study(out)
    assert sorted((d.scene, d.name) for d in descriptors) == [("plain", "pt"), ("plain", "pt4"), ("sc", "pt"),
                                                               ("sc", "pt4")]
    for d in descriptors:
        if d.scene == "sc":
            assert Path(d.reference) == out / "references" / "sc.exr"
        else:
            assert d.reference == "mean"


def test_resume_refuses_a_changed_reference_table_and_extends_a_larger_one(folder):
    toml = _write(folder, reference='reference = { algorithm = "pt", spp = 64, runs = 3 }', runs=2)
    out = folder / "out"
    assert generate(toml, out=out, workers=2, progress=False).ok
    seeds = [r["seed"] for r in Manifest(out).reference_runs()]
    for line, words in [('reference = { algorithm = "pt", spp = 128, runs = 3 }', "scene[0].reference.spp = 128"),
                        ('reference = { algorithm = "pt4", spp = 64, runs = 3 }', "scene[0].reference.algorithm"),
                        ('reference = { algorithm = "pt", spp = 64, runs = 2 }', "scene[0].reference.runs = 2 is "
                                                                                 "smaller than the 3")]:
        _write(folder, reference=line, runs=2)
        with pytest.raises(StudyError) as info:
            generate(toml, out=out, workers=2, progress=False)
        assert words in str(info.value)
    # a reference file for the other scene is no change of the runs: allowed, as before
    (folder / "ref.exr").write_bytes((out / "references" / "sc.exr").read_bytes())
    _write(folder, reference='reference = { algorithm = "pt", spp = 64, runs = 3 }', runs=2,
           plain_reference='reference = "ref.exr"')
    assert generate(toml, out=out, workers=2, progress=False).rendered == 0
    assert {(p["scene"], p["reference"]) for p in Manifest(out).pair_info()} == {
        ("sc", "references/sc.exr"), ("plain", str((folder / "ref.exr").resolve()))}
    # a larger `runs` of the reference renders the new ones only, keeps the old seeds, rewrites the mean
    (folder / "seeds.log").unlink()
    _write(folder, reference='reference = { algorithm = "pt", spp = 64, runs = 5 }', runs=2)
    ext = generate(toml, out=out, workers=2, progress=False)
    assert ext.ok and ext.rendered == 0 and ext.references[0]["rendered"] == 2
    assert sorted(_logged(folder)) == sorted(reference_seed(5, 4, 0, i) for i in (3, 4))
    meta = _check_reference(folder, runs=5)
    assert meta["seeds"][:3] == seeds


def _reference_done(out: Path) -> int:
    try:
        with sqlite3.connect(out / "manifest.sqlite", timeout=1) as db:
            return db.execute("SELECT COUNT(*) FROM reference_runs WHERE status = 'done'").fetchone()[0]
    except sqlite3.Error:
        return 0


@pytest.mark.slow
def test_sigkill_during_the_reference_runs_then_resume_renders_only_what_is_missing(folder):
    toml = _write(folder, reference='reference = { algorithm = "pt", spp = 64, runs = 4 }', runs=2)
    out = folder / "out"
    (folder / "gated").write_text("")
    proc = subprocess.Popen([LTERROR, "generate", str(toml), "--out", str(out), "--workers", "2", "--no-progress"],
                            cwd=folder, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None and _reference_done(out) < 2:
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read().decode()
        # exactly two reference renders passed the gate; the other two wait in it: no race here
        assert _reference_done(out) == 2
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    m = Manifest(out)
    done = m.reference_runs()
    assert len(done) == 2 and m.runs() == []  # the reference runs went first; no pair run is counted
    m.close()
    assert not (out / "references" / "sc.exr").exists()
    assert {p["reference"] for p in Manifest(out).pair_info()} == {None}  # no reference before it is complete

    (folder / "gate").write_text("")
    (folder / "seeds.log").unlink()
    summary = generate(toml, out=out, workers=2, progress=False)
    assert summary.ok and summary.rendered == 8
    assert summary.references[0]["skipped"] == 2 and summary.references[0]["rendered"] == 2
    all_ref = [reference_seed(5, 4, 0, i) for i in range(4)]
    pair_seeds = [derive_seed(5, p, i) for p in range(4) for i in range(2)]
    left = sorted(set(all_ref) - {r["seed"] for r in done})
    assert sorted(_logged(folder)) == sorted(pair_seeds + left)  # the done ones are not rendered again
    _check_reference(folder, runs=4)


@pytest.mark.slow
def test_a_reference_run_past_its_timeout_fails_and_no_reference_is_written(folder):
    toml = _write(folder, reference='reference = { algorithm = "pt", spp = 64, runs = 2, timeout = 1 }', runs=2,
                  timeout="timeout = 300", retries=0)
    (folder / "hang").write_text("")
    out = folder / "out"
    summary = generate(toml, out=out, workers=2, progress=False)
    assert not summary.ok and summary.done == summary.total == 8
    failed = [f for f in summary.failed if f.get("reference")]
    assert len(failed) == 2 == len(summary.failed)
    assert all("timeout = 1" in f["error"] for f in failed)
    assert "reference of sc (pt) #" in summary.format()
    assert summary.references[0]["mean"] is None and not (out / "references" / "sc.exr").exists()
    m = Manifest(out)
    assert {p["reference"] for p in m.pair_info()} == {None}
    assert [r["status"] for r in m.reference_runs(status=None)] == ["failed", "failed"]
    m.close()
    # the CLI says so with exit status 1
    proc = subprocess.run([LTERROR, "generate", str(toml), "--out", str(out), "--no-progress"], cwd=folder,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1 and "reference of sc (pt)" in proc.stdout and "Traceback" not in proc.stderr
