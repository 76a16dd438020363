"""Budget ladders in studies: validation, their own seeds, folders and descriptors, resume and a
rung added later; the rate of Mitsuba's independent path tracer over a real ladder."""

from __future__ import annotations

from pathlib import Path

import pytest

from lterror.errors import StudyError
from lterror.manifest import Manifest
from lterror.naming import algorithm_stem, pair_path, rung_label, rung_of, slugify
from lterror.runner import derive_seed, generate, run_seed
from lterror.study import MAX_LADDER_RUNS, parse_study
from study_checks import gate_algorithm, generate_and_kill

BUDGET_SECONDS = 60

STUDY = """
name = "ladder"
seed = 4
runs = {runs}
resolution = [16, 16]
[[scene]]
name = "cornell"
[[algorithm]]
name = "pt"
renderer = "mitsuba"
max_depth = 2
spp = 2
budgets = {budgets}
[[algorithm]]
name = "pt 2x"
renderer = "mitsuba"
max_depth = 2
spp = 2
"""


def test_rung_names_never_meet_an_algorithms():
    assert rung_label("pt", 1) == "pt" and rung_label("pt", 4) == "pt @4x"
    assert rung_of("pt @4x") == ("pt", 4) and rung_of("pt 4x") is None and rung_of("pt @0x") is None
    # '@' is in no slug: rung 2 of "pt" and an algorithm named "pt 2x" get distinct files
    assert algorithm_stem("pt @2x") == "pt@2x" != algorithm_stem("pt 2x") == slugify("pt 2x") == "pt-2x"
    assert pair_path("cornell", "pt @2x") == "cornell/pt@2x"


def test_a_ladder_parses_into_rungs_with_multiplied_budgets():
    s = parse_study(STUDY.format(runs=3, budgets="[4, 1, 2]"))
    pt = s.algorithms[0]
    assert pt.budgets == (1, 2, 4) and "budgets" not in pt.options
    rendered = [(pos, a.name, a.spp, a.multiple) for pos, _, a in s.rendered_pairs()]
    assert rendered == [(0, "pt", 2, 1), (0, "pt @2x", 4, 2), (0, "pt @4x", 8, 4), (1, "pt 2x", 2, 1)]
    assert pt.rung(4).options["spp"] == 8 and pt.rung(4).ladder == "pt"
    # budgets are not the study's identity: rungs may be added on resume
    assert s.identity() == parse_study(STUDY.format(runs=3, budgets="[1, 2]")).identity()


def test_time_ladders_multiply_target_seconds():
    text = STUDY.format(runs=3, budgets="[1, 3]").replace("spp = 2\nbudgets", "target_seconds = 0.5\nbudgets", 1)
    rung = parse_study(text).algorithms[0].rung(3)
    assert rung.target_seconds == 1.5 and rung.spp is None and "spp" not in rung.options


@pytest.mark.parametrize("budgets, words", [
    ("[2, 4]", "lacks 1"),
    ("[1, 2, 2]", "lists 2 twice"),
    ("[1, 64]", "from 1 to 32"),
    ("[1, 2.5]", "distinct integers"),
    ("[1]", "at least two rungs"),
    ('"1, 2"', "must be a list"),
])
def test_bad_budgets_are_named(budgets, words):
    with pytest.raises(StudyError) as err:
        parse_study(STUDY.format(runs=3, budgets=budgets))
    msg = str(err.value)
    assert "algorithm[0].budgets" in msg and words in msg, msg


def test_a_name_of_the_rungs_form_and_too_many_runs_are_refused():
    with pytest.raises(StudyError, match=r"algorithm\[1\]\.name = 'pt @2x' has the form of a budget ladder"):
        parse_study(STUDY.format(runs=3, budgets="[1, 2]").replace('name = "pt 2x"', 'name = "pt @2x"'))
    with pytest.raises(StudyError, match=rf"at most {MAX_LADDER_RUNS} runs per rung"):
        parse_study(STUDY.format(runs=MAX_LADDER_RUNS + 1, budgets="[1, 2]"))
    with pytest.raises(StudyError, match="rung 2 needs spp"):
        parse_study(STUDY.format(runs=3, budgets="[1, 2]").replace("spp = 2\nbudgets", f"spp = {2**30}\nbudgets", 1))


def test_rung_seeds_are_their_own_and_do_not_move():
    assert run_seed(4, 0, 5) == derive_seed(4, 0, 5)  # rung 1 is the algorithm's own runs
    seeds = {run_seed(4, p, i, multiple=m) for p in range(3) for m in (1, 2, 4, 8, 32) for i in range(300)}
    assert len(seeds) == 3 * 5 * 300
    assert run_seed(4, 1, 7, multiple=8) == derive_seed(4, 1, 7 * 1 + 7 * MAX_LADDER_RUNS)
    with pytest.raises(ValueError):
        run_seed(4, 0, MAX_LADDER_RUNS, multiple=2)


def _rows(out: Path) -> dict[str, list[dict]]:
    with Manifest(out) as m:
        rows = m.runs(status=None)
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["algorithm"], []).append(r)
    return by


def _noise_study(tmp_path: Path, budgets: str, *, runs: int = 3) -> str:
    """A ladder ``noise`` and an algorithm named ``noise 2x``, both a `command` renderer writing
    noise from its seed (no renderer to start: fast); scene a file the command ignores."""
    folder = tmp_path / "noise"
    folder.mkdir(exist_ok=True)
    table, gate = gate_algorithm(folder, name="noise")
    gate.touch()  # always open
    (tmp_path / "scene.txt").write_text("the command renderer ignores its scene")
    other = table.replace('name = "noise"', 'name = "noise 2x"')
    return (f'name = "ladder"\nseed = 4\nruns = {runs}\nresolution = [8, 8]\n[[scene]]\nname = "s"\n'
            f'file = "scene.txt"\n' + table + f"budgets = {budgets}\n" + other)


def test_a_ladder_renders_each_rung_in_its_folder_and_a_later_rung_alone(tmp_path):
    toml = tmp_path / "study.toml"
    toml.write_text(_noise_study(tmp_path, "[1, 2]"))
    out = tmp_path / "out"
    summary = generate(toml, out=out, progress=False, workers=2)
    assert summary.ok and summary.rendered == 9
    rows = _rows(out)
    assert sorted(rows) == ["noise", "noise 2x", "noise @2x"]
    assert {r["spp"] for r in rows["noise @2x"]} == {2} and {r["spp"] for r in rows["noise"]} == {1}
    assert {Path(r["path"]).parent.as_posix() for r in rows["noise @2x"]} == {"runs/s/noise@2x"}
    assert {Path(r["path"]).parent.as_posix() for r in rows["noise 2x"]} == {"runs/s/noise-2x"}
    assert [r["seed"] for r in rows["noise @2x"]] == [run_seed(4, 0, i, multiple=2) for i in range(3)]
    before = {r["path"]: r["seed"] for rs in rows.values() for r in rs}
    # a rung added later: only its runs are rendered, every other seed and file stays
    toml.write_text(_noise_study(tmp_path, "[1, 2, 4]"))
    summary = generate(toml, out=out, progress=False, workers=2)
    assert summary.ok and (summary.rendered, summary.skipped) == (3, 9)
    rows = _rows(out)
    assert {r["path"]: r["seed"] for a, rs in rows.items() if a != "noise @4x" for r in rs} == before
    assert {r["spp"] for r in rows["noise @4x"]} == {4}

    from lterror.analysis import analyze_study

    ds = {d.name: d for d in analyze_study(out)}
    assert sorted(ds) == ["noise", "noise 2x", "noise @2x", "noise @4x"]
    assert ds["noise 2x"].rung is None
    assert ds["noise"].rung["multiple"] == 1 and ds["noise @4x"].rung == {
        "ladder": "noise", "multiple": 4, "spp": 4.0, "target_seconds": None,
        "seconds": pytest.approx(sum(r["seconds"] for r in rows["noise @4x"]) / 3)}
    assert (out / "descriptors" / "s" / "noise@4x.json").is_file()
    assert (out / "descriptors" / "s" / "noise-2x.json").is_file()


@pytest.mark.slow
def test_a_ladder_study_killed_mid_way_resumes(tmp_path):
    """SIGKILL once 4 runs are done (a gated algorithm last, so that the study cannot end first);
    the resume renders every run of every rung exactly once with its seed."""
    gate_table, gate = gate_algorithm(tmp_path)
    text = _noise_study(tmp_path, "[1, 2, 4]", runs=4).split("[[algorithm]]")
    text = "[[algorithm]]".join(text[:2]) + gate_table  # the ladder, then the gated algorithm
    toml = tmp_path / "study.toml"
    toml.write_text(text)
    out = tmp_path / "out"
    done = generate_and_kill(toml, out, after=4, gate=gate)
    assert 4 <= done < 16
    summary = generate(toml, out=out, progress=False, workers=2)
    assert summary.ok and summary.skipped == done and summary.done == 16
    rows = _rows(out)
    for name, m in (("noise", 1), ("noise @2x", 2), ("noise @4x", 4)):
        assert sorted((r["idx"], r["seed"]) for r in rows[name]) == [(i, run_seed(4, 0, i, multiple=m)) for i in range(4)]
        assert all(r["status"] == "done" for r in rows[name]) and {r["spp"] for r in rows[name]} == {m}
    seeds = [r["seed"] for rs in rows.values() for r in rs]
    assert len(set(seeds)) == len(seeds) == 16


MITSUBA_LADDER = """
name = "pt rate"
seed = 10
runs = 24
resolution = [32, 48]
[[scene]]
name = "cornell"
[[algorithm]]
name = "pt"
renderer = "mitsuba"
sampler = "independent"
max_depth = 3
spp = 4
budgets = [1, 2, 4, 8]
"""


@pytest.mark.slow
def test_independent_path_tracing_converges_at_one_over_t_in_every_band(tmp_path):
    """Mitsuba's path tracer with the independent sampler on cornell (32 x 48: the centred 32 x 32
    region leaves the ceiling light out, whose edge pixels would dominate the error), ladder
    1, 2, 4, 8, N = 24: the rate per sample (T = spp, deterministic given the seeds) of the mid
    and high bands and of the total MSE lies in [0.85, 1.15]; the low band, whose interval is
    about +-0.25 at this size, has 1 in its interval. Deterministic given the seeds (T = spp);
    over study seeds the checks fail about 6 % of the time (5 % for the low band's interval,
    0.3 % for each point estimate at its standard error of about 0.05)."""
    import lterror
    from lterror.analysis import analyze_study

    toml = tmp_path / "study.toml"
    toml.write_text(MITSUBA_LADDER)
    assert generate(toml, out=tmp_path / "out", progress=False, workers=2).ok
    ds = analyze_study(tmp_path / "out")
    fit = lterror.convergence(ds, time="spp").fits[0]
    assert fit.times == (4.0, 8.0, 16.0, 32.0)
    for band in ("mid", "high"):
        assert 0.85 <= fit.bands[band].alpha <= 1.15, fit.verdicts()
    assert 0.85 <= fit.mse.alpha <= 1.15, fit.verdicts()
    lo, hi = fit.bands["low"].alpha_ci95
    assert lo <= 1.0 <= hi, fit.verdicts()
    # with T the measured seconds the fit is made and says so; its value is not checked: on a
    # shared 2-core machine a rung's seconds can double under load (docs/convergence.md)
    measured = lterror.convergence(ds).fits[0]
    assert measured.time == "seconds" and measured.times[0] < measured.times[-1]
    assert any("measured mean seconds" in n for n in measured.notes)
