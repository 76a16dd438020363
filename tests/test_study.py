"""Study files: a valid one parses; each bad one gives its own clear error (API and CLI)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from lterror.errors import StudyError
from lterror.naming import slugify
from lterror.study import load_study, parse_study

GOOD = """
name = "caustics"
seed = 1
runs = 4
resolution = [64, 48]
[[scene]]
name = "caustic"
[[scene]]
name = "rough box"
builtin = "box"
glass_roughness = 0.03125
[[algorithm]]
name = "PT (indep.)"
renderer = "mitsuba"
integrator = "path"
sampler = "independent"
max_depth = 8
spp = 4
[[algorithm]]
name = "pt-ld"
renderer = "mitsuba"
sampler = "ldsampler"
target_seconds = 0.5
"""


def test_good_study_parses():
    s = parse_study(GOOD)
    assert (s.name, s.seed, s.runs, s.resolution, s.threads) == ("caustics", 1, 4, (64, 48), 1)
    assert [x.name for x in s.scenes] == ["caustic", "rough box"]
    assert s.scenes[1].builtin == "box" and s.scenes[1].params == {"glass_roughness": 0.03125}
    assert [a.slug for a in s.algorithms] == ["pt-indep", "pt-ld"]
    assert s.algorithms[0].spp == 4 and s.algorithms[0].target_seconds is None
    assert s.algorithms[1].spp is None and s.algorithms[1].target_seconds == 0.5
    assert len(s.pairs()) == 4
    # identity ignores runs (a study may be extended) but not budgets
    assert s.identity() == parse_study(GOOD.replace("runs = 4", "runs = 8")).identity()
    assert s.identity() != parse_study(GOOD.replace("spp = 4", "spp = 8")).identity()


def test_threads_per_algorithm():
    """An [[algorithm]]'s threads: its own key, else the study's, else its renderer's preference
    (1 for Mitsuba; Cycles' 2 is tested in tests/render/test_cycles.py)."""
    s = parse_study(GOOD.replace('spp = 4\n', 'spp = 4\nthreads = 2\n'))
    assert [a.threads for a in s.algorithms] == [2, 1] and s.max_threads() == 2
    s = parse_study(GOOD.replace("runs = 4", "runs = 4\nthreads = 3"))
    assert [a.threads for a in s.algorithms] == [3, 3]
    with pytest.raises(StudyError, match=r"algorithm\[0\]\.threads = 0 must be an integer >= 1"):
        parse_study(GOOD.replace('spp = 4\n', 'spp = 4\nthreads = 0\n'))


def test_file_scene_resolves_relative_to_the_study(tmp_path):
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "x.xml").write_text("<scene version='3.0.0'/>")
    toml = tmp_path / "s.toml"
    toml.write_text(GOOD.replace('name = "caustic"', 'name = "x"\nfile = "scenes/x.xml"'))
    s = load_study(toml)
    assert s.scenes[0].file == (tmp_path / "scenes" / "x.xml").resolve()
    assert s.scenes[0].builtin is None


def _mutate(old: str, new: str) -> str:
    assert old in GOOD
    return GOOD.replace(old, new, 1)


BAD = [
    # (change to GOOD, fragments the message must contain)
    (("seed = 1", "seed = 1\ncolour = 3"), ["colour", "allowed keys", "runs"]),
    (("spp = 4", "spp = 4\nsamples = 3"), ["algorithm[0].samples", "allowed keys", "max_depth"]),
    (('name = "caustic"', 'name = "nope"'), ["scene[0].name", "'nope'", "cornell", "caustic"]),
    (("glass_roughness = 0.03125", "roughness = 1"), ["scene[1]", "roughness"]),
    (('sampler = "ldsampler"', 'sampler = "sobol"'), ["algorithm[1].sampler", "sobol", "independent", "ldsampler"]),
    (('integrator = "path"', 'integrator = "bdpt"'), ["algorithm[0].integrator", "bdpt", "ptracer"]),
    (('renderer = "mitsuba"', 'renderer = "blender"'), ["algorithm[0].renderer", "blender", "command", "mitsuba"]),
    (("runs = 4", "runs = 1"), ["runs = 1", ">= 2"]),
    (("runs = 4", 'runs = "many"'), ["runs", "integer"]),
    (("spp = 4", "spp = 0"), ["algorithm[0].spp", ">= 1"]),
    (("target_seconds = 0.5", "target_seconds = -1"), ["algorithm[1].target_seconds", "positive"]),
    (("target_seconds = 0.5", "target_seconds = 0.5\nspp = 3"), ["algorithm[1]", "both", "spp", "target_seconds"]),
    (("spp = 4", ""), ["algorithm[0]", "neither", "spp", "target_seconds"]),
    (("seed = 1", ""), ["seed is missing"]),
    (("resolution = [64, 48]", "resolution = [64]"), ["resolution", "[width, height]"]),
    (('name = "pt-ld"', 'name = "PT indep"'), ["algorithm[1].name", "pt-indep"]),
    (("max_depth = 8", "max_depth = 0"), ["algorithm[0].max_depth"]),
    (("[[scene]]", "[scene_x]\n[[scene]]"), ["scene_x", "allowed keys"]),
    # non-finite and absurd values are refused when the study is read, never fail in every run
    (("target_seconds = 0.5", "target_seconds = inf"),
     ["algorithm[1].target_seconds = inf must be a finite positive number of seconds"]),
    (("target_seconds = 0.5", "target_seconds = nan"), ["algorithm[1].target_seconds = nan", "finite"]),
    (("spp = 4", "spp = 4\ntimeout = inf"), ["algorithm[0].timeout = inf must be a finite positive number"]),
    (("spp = 4", "spp = 4\ntimeout = 1e300"), ["algorithm[0].timeout = 1e+300", "at most 1e+06"]),
    # limits (lterror.study.MAX_*)
    (("runs = 4", "runs = 4\nthreads = 100000"), ["threads = 100000", "<= 1024"]),
    (("resolution = [64, 48]", "resolution = [100000, 100000]"), ["resolution = [100000, 100000]", "16384"]),
    (("resolution = [64, 48]", "resolution = [64, 16385]"), ["resolution = [64, 16385]", "from 2 to 16384"]),
    (("spp = 4", "spp = 100000000000000000"), ["algorithm[0].spp = 100000000000000000", "<= 2147483647"]),
    (("spp = 4", "spp = 1e17"), ["algorithm[0].spp = 1e+17 must be an integer"]),
    (("max_depth = 8", "max_depth = 100000000000000000000"), ["algorithm[0].max_depth", "<= 2147483647"]),
    (("max_depth = 8", "max_depth = 1e20"), ["algorithm[0].max_depth = 1e+20 must be an integer"]),
    (("max_depth = 8", "max_depth = 8\nrr_depth = 10000000000"), ["algorithm[0].rr_depth", "out of range", "32-bit"]),
]


@pytest.mark.parametrize("change,fragments", BAD, ids=[b[0][1].split("\n")[-1][:30] or "removed " + b[0][0]
                                                        for b in BAD])
def test_bad_study_gives_clear_error(change, fragments, tmp_path):
    path = tmp_path / "study.toml"
    path.write_text(_mutate(*change))
    with pytest.raises(StudyError) as info:
        load_study(path)
    msg = str(info.value)
    assert str(path) in msg
    for f in fragments:
        assert f in msg, (f, msg)


def test_no_tables_and_bad_toml(tmp_path):
    with pytest.raises(StudyError, match=r"no \[\[algorithm\]\] table"):
        parse_study('name = "a"\nseed = 1\nruns = 2\n[[scene]]\nname = "cornell"\n')
    with pytest.raises(StudyError, match="not a valid TOML"):
        parse_study("name = ")
    with pytest.raises(StudyError, match="no such study file"):
        load_study(tmp_path / "missing.toml")
    with pytest.raises(StudyError, match=r"scene\[0\].file .*no such file"):
        parse_study(GOOD.replace('name = "caustic"', 'name = "x"\nfile = "nothere.xml"'))


def test_command_renderer_needs_a_scene_file_and_placeholders():
    cmd = GOOD.replace('renderer = "mitsuba"\nintegrator', 'renderer = "command"\n'
                       'command = ["true", "{seed}", "{spp}", "{out}", "{scene}"]\nintegrator', 1)
    with pytest.raises(StudyError, match=r"needs a scene file"):
        parse_study(cmd)
    bad = GOOD.replace('renderer = "mitsuba"\nintegrator', 'renderer = "command"\n'
                       'command = ["true", "{seed}", "{samples}", "{out}"]\nintegrator', 1)
    with pytest.raises(StudyError, match=r"algorithm\[0\].*unknown placeholder \{samples\}.*\{spp\}"):
        parse_study(bad)


def test_cli_reports_a_bad_study_without_traceback(tmp_path):
    path = tmp_path / "study.toml"
    path.write_text(GOOD.replace('sampler = "ldsampler"', 'sampler = "sobol"'))
    exe = Path(sys.executable).with_name("lterror")  # the installed entry point, as a user runs it
    proc = subprocess.run([str(exe), "generate", str(path), "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "algorithm[1].sampler" in proc.stderr and "ldsampler" in proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name,slug", [("PT (ld, 16 spp)", "pt-ld-16-spp"), ("Café/../x", "cafe-..-x"),
                                       ("..", None), ("???", None), ("a" * 200, None), ("CON", "con_"),
                                       (".hidden", "hidden")])
def test_slugify(name, slug):
    s = slugify(name)
    if slug is not None:
        assert s == slug
    assert s and s == slugify(name)  # non-empty and stable
    assert "/" not in s and not s.startswith(".") and s not in (".", "..") and len(s) <= 80
    assert Path(s).name == s
    assert slugify("a" * 200) != slugify("a" * 199 + "b")
