"""The runner on real renders: seeds, SIGKILL and resume, retries, calibration, independence."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from lterror.errors import StudyError
from lterror.io import read_image
from lterror.manifest import Manifest
from lterror.runner import derive_seed, generate
from study_checks import check_complete, gate_algorithm, generate_and_kill


STUDY = """
name = "kill me"
seed = 11
runs = {runs}
resolution = [32, 32]
[[scene]]
name = "cornell"
file = "cornell.xml"
[[algorithm]]
name = "pt"
renderer = "mitsuba"
max_depth = 4
spp = {spp}
[[algorithm]]
name = "pt strat"
renderer = "mitsuba"
sampler = "stratified"
max_depth = 4
spp = {spp}
"""


def test_seeds_are_unique_stable_and_fit_int32():
    seeds = [derive_seed(1, p, i) for p in range(64) for i in range(4000)]
    assert len(set(seeds)) == len(seeds)
    assert min(seeds) >= 0 and max(seeds) < 2**31
    # stable: pinned values (a resume, another process or another machine must derive the same
    # seeds, or a study's runs would change); another study seed gives other seeds
    assert [derive_seed(1, 3, 17), derive_seed(1, 0, 0), derive_seed(2019, 1, 7)] == [1689337154, 386788323, 1398218338]
    assert derive_seed(2, 3, 17) == 1885076086
    with pytest.raises(ValueError):
        derive_seed(1, 0, 2**20)


ALGORITHMS = ("pt", "pt strat", "gate")


def _check_complete(out: Path, runs: int) -> list[dict]:
    return check_complete(out, algorithms=ALGORITHMS, runs=runs, study_seed=11, shape=(32, 32, 3))


@pytest.mark.slow
def test_sigkill_then_resume_then_extend(tmp_path):
    """SIGKILL of `lterror generate` once 3 runs are done (Mitsuba renders in flight on two
    workers), resume, lose a file, extend. The built-in cornell exported as a Mitsuba file, so that
    a gated `command` algorithm (last) can share it: the study cannot end before the kill."""
    from lterror.render.mitsuba import write_mitsuba_xml
    from lterror.scenes import builtin_scene

    write_mitsuba_xml(builtin_scene("cornell"), tmp_path / "cornell.xml", resolution=(32, 32))
    gate_table, gate = gate_algorithm(tmp_path)

    def study(runs: int, spp: int) -> str:
        return STUDY.format(runs=runs, spp=spp) + gate_table

    toml = tmp_path / "study.toml"
    toml.write_text(study(8, 256))
    out = tmp_path / "out"
    total = 8 * len(ALGORITHMS)
    done = generate_and_kill(toml, out, after=3, gate=gate)
    # at least the 3 waited for; at most the Mitsuba runs, as the gated ones could not end
    assert 3 <= done <= 16, done
    summary = generate(toml, out=out, progress=False, workers=2)
    assert summary.ok and summary.skipped == done and summary.rendered == total - done, summary.format()
    rows = _check_complete(out, 8)

    # nothing left: a second resume renders nothing; a lost file is rendered again, bit-identically
    victim = out / rows[0]["path"]
    before = read_image(victim)
    victim.unlink()
    again = generate(toml, out=out, progress=False, workers=1)
    assert again.rendered == 1 and again.skipped == total - 1
    assert np.array_equal(read_image(victim), before)

    # a larger `runs` extends the study and keeps the old seeds; anything else changed is refused
    toml.write_text(study(10, 256))
    ext = generate(toml, out=out, progress=False, workers=2)
    assert ext.rendered == 2 * len(ALGORITHMS) and ext.ok
    rows2 = _check_complete(out, 10)
    assert {(r["algorithm"], r["idx"], r["seed"]) for r in rows} <= {(r["algorithm"], r["idx"], r["seed"]) for r in rows2}
    toml.write_text(study(10, 64))
    with pytest.raises(StudyError, match="study file changed.*algorithm"):
        generate(toml, out=out, progress=False)
    toml.write_text(study(6, 256))
    with pytest.raises(StudyError, match="runs = 6 is smaller than the 10"):
        generate(toml, out=out, progress=False)


FLAKY = """
import random, struct, sys
seed, spp, out, log = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]
with open(log, "a") as fh:
    fh.write(f"{seed}\\n")
if seed % 3 == 0:
    sys.exit(f"cannot render seed {seed}")
rng = random.Random(seed)
with open(out, "wb") as fh:  # an 8x8 RGB PFM of noise
    fh.write(b"PF\\n8 8\\n-1.0\\n" + struct.pack("<192f", *(rng.random() for _ in range(192))))
"""


def test_failed_runs_retry_with_the_same_seed(tmp_path):
    """A research renderer (a Python script) that fails on every seed divisible by 3."""
    (tmp_path / "renderer.py").write_text(FLAKY)
    (tmp_path / "scene.txt").write_text("scene")
    log = tmp_path / "seeds.log"
    toml = tmp_path / "study.toml"
    toml.write_text(f"""
name = "flaky"
seed = 4
runs = 12
retries = 2
[[scene]]
name = "s"
file = "scene.txt"
[[algorithm]]
name = "flaky"
renderer = "command"
spp = 2
output = "pfm"
command = ["{sys.executable}", "-S", "renderer.py", "{{seed}}", "{{spp}}", "{{out}}", "{log}"]
""")
    seeds = [derive_seed(4, 0, i) for i in range(12)]
    bad = {s for s in seeds if s % 3 == 0}
    assert 0 < len(bad) < 12  # holds for study seed 4
    summary = generate(toml, out=tmp_path / "out", workers=2, progress=False)
    assert summary.done == 12 - len(bad)
    assert {f["seed"] for f in summary.failed} == bad and all(f["attempts"] == 3 for f in summary.failed)
    tried = [int(x) for x in log.read_text().split()]
    assert sorted(tried) == sorted(seeds + 2 * sorted(bad))  # each bad seed 3 times, no new seeds
    m = Manifest(tmp_path / "out")
    failed = m.runs(status="failed")
    assert {r["seed"] for r in failed} == bad
    assert all("cannot render seed" in r["error"] for r in failed)
    # a resume tries the failed ones again, with their seeds, and only them
    log.write_text("")
    again = generate(toml, out=tmp_path / "out", workers=2, progress=False)
    assert again.skipped == 12 - len(bad) and {f["seed"] for f in again.failed} == bad
    assert set(int(x) for x in log.read_text().split()) == bad


@pytest.mark.slow
def test_calibration_lands_near_the_target(tmp_path):
    toml = tmp_path / "study.toml"
    toml.write_text("""
name = "cal"
seed = 2
runs = 4
resolution = [32, 32]
[[scene]]
name = "cornell"
[[algorithm]]
name = "pt"
renderer = "mitsuba"
max_depth = 4
target_seconds = 0.5
""")
    summary = generate(toml, out=tmp_path / "out", workers=2, progress=False)
    assert summary.ok
    (cal,) = summary.calibrations
    assert not cal["cached"]
    _assert_calibration_followed_its_rule(cal, target=0.5)
    m = Manifest(tmp_path / "out")
    stored = m.calibration("cornell", "pt")
    assert stored["spp"] == cal["spp"] and stored["workers"] == 2
    assert stored["measurements"] == cal["measurements"]
    assert len(m.runs()) == 4 and all(r["spp"] == cal["spp"] for r in m.runs())
    assert generate(toml, out=tmp_path / "out", progress=False).calibrations[0]["cached"]


def test_calibration_renders_with_seeds_spread_like_a_runs():
    """The calibration's renders get seeds drawn like a run's, not the top of the range (LuxCore's
    Metropolis sampler renders seed 2**31 - 2 at twice a run's time: docs/luxcore.md); each render
    its own, the same ones every time."""
    from lterror.executors import Outcome
    from lterror.runner import calibration as runner
    from lterror.runner.seeds import derive_seed

    class Timed:
        """An executor whose renders take 10 ms per spp (the search's rule is tested above)."""

        def __init__(self):
            self.seeds: list[int] = []

        def broadcast(self, task):
            self.seeds.append(task.seed)
            return [Outcome(task, True, seconds=0.01 * task.spp, spp=task.spp, version="timed")] * 2

    first, second = Timed(), Timed()
    cal = runner.calibrate(first, "job", 0.37)
    runner.calibrate(second, "job", 0.37)
    assert 37 * 0.9 <= cal["spp"] <= 37 * 1.1 and len(first.seeds) >= 4
    assert first.seeds == second.seeds == [runner.calibration_seed(k) for k in range(len(first.seeds))]
    assert len(set(first.seeds)) == len(first.seeds)
    assert all(0 <= s < 2**31 - 2**24 for s in first.seeds), first.seeds
    assert runner.calibration_seed(0) == derive_seed(runner._CALIBRATION_KEY, 0, 0)


def _assert_calibration_followed_its_rule(cal: dict, *, target: float) -> None:
    """What :func:`lterror.runner.calibrate` guarantees whatever the clock shows (a loaded machine
    makes the times, and so the measurements, differ from run to run): each measurement's time is
    the median over the workers; the search replayed on the recorded times asks for exactly the
    recorded budgets and stops where the real one stopped (its own stopping rule, at most
    ``_MAX_CALIBRATION_MEASUREMENTS``); the chosen spp is the measured one closest to the target in
    log time."""
    import math
    import statistics

    from lterror.runner import calibration as runner
    from lterror.executors import Outcome

    ms = cal["measurements"]
    assert 1 <= len(ms) <= runner._MAX_CALIBRATION_MEASUREMENTS
    assert ms[0]["spp"] == 1  # the search starts at 1 spp (the path tracer renders what it is asked)
    for m in ms:
        assert len(m["all"]) == 2 and m["seconds"] == statistics.median(m["all"]), m

    class Replay:
        """An executor that answers the i-th broadcast with the i-th recorded measurement."""

        def __init__(self):
            self.asked: list[int] = []

        def broadcast(self, task):
            i = len(self.asked)
            self.asked.append(task.spp)
            assert i < len(ms), f"the replayed search asks for a measurement #{i + 1} the real one did not make"
            return [Outcome(task, True, seconds=t, spp=ms[i]["spp"], version="replay") for t in ms[i]["all"]]

    ex = Replay()
    again = runner.calibrate(ex, "job", target)
    assert again["measurements"] == ms and len(ex.asked) == len(ms)
    assert again["spp"] == cal["spp"] and again["seconds"] == cal["seconds"]
    best = min(ms, key=lambda m: abs(math.log(m["seconds"] / target)))
    assert (cal["spp"], cal["seconds"]) == (best["spp"], best["seconds"])


@pytest.mark.slow
def test_runs_have_independent_errors(tiny_study):
    """Residuals of disjoint run pairs are uncorrelated. Spearman's rank correlation (the errors at
    4 spp are heavy-tailed: a few fireflies dominate Pearson's) of per-pixel luminance differences,
    1024 pixels: for independent runs it is about N(0, 1/1023), sd 0.031, so the bound 0.15 is
    4.8 sd: false failure about 2e-6 per pair, 1e-5 for the six pairs (and the seeds are fixed)."""
    from scipy.stats import spearmanr

    m = Manifest(tiny_study)
    for _, alg in m.pairs():
        imgs = [read_image(tiny_study / r["path"]).astype(np.float64).mean(axis=2).ravel()
                for r in m.runs(algorithm=alg)]
        assert len(imgs) == 8
        for a, b, c, d in [(0, 1, 2, 3), (4, 5, 6, 7), (0, 2, 4, 6)]:
            r = spearmanr(imgs[a] - imgs[b], imgs[c] - imgs[d])[0]
            assert abs(r) < 0.15, (alg, r)
        # and a run is correlated with itself: the statistic can fail
        assert spearmanr(imgs[0] - imgs[1], imgs[0] - imgs[2])[0] > 0.3


@pytest.mark.slow
def test_calibration_searches_from_the_budget_really_rendered(tmp_path):
    """LuxCore's metropolis sampler renders at least 4 spp: calibration measurements must be
    recorded at what was rendered, never at the 1 or 2 spp that were asked for."""
    toml = tmp_path / "study.toml"
    toml.write_text("""
name = "cal-min"
seed = 4
runs = 2
resolution = [16, 16]
[[scene]]
name = "cornell"
[[algorithm]]
name = "mlt"
renderer = "luxcore"
sampler = "metropolis"
large_step_rate = 0.5
burnin_samples = 0
max_depth = 4
target_seconds = 0.3
""")
    summary = generate(toml, out=tmp_path / "out", workers=1, progress=False)
    assert summary.ok, summary.format()
    (cal,) = summary.calibrations
    spps = [m["spp"] for m in cal["measurements"]]
    assert min(spps) >= 4, spps
    assert cal["spp"] >= 4


@pytest.mark.slow
def test_a_render_past_its_timeout_is_stopped_and_counted_failed(tmp_path):
    """An in-process renderer cannot be interrupted from inside: a LuxCore run of 10^8 spp (hours)
    with ``timeout = 1`` has its worker stopped about 3 s after the render started (timeout plus
    the grace), is recorded failed with a message that says what to do, and the worker is replaced:
    the other algorithm's runs still render."""
    import time

    from lterror.executors import timeout_grace

    toml = tmp_path / "study.toml"
    toml.write_text("""
name = "hang"
seed = 3
runs = 2
retries = 0
resolution = [16, 16]
[[scene]]
name = "cornell"
[[algorithm]]
name = "endless"
renderer = "luxcore"
integrator = "path"
spp = 100000000
timeout = 1
[[algorithm]]
name = "quick"
renderer = "mitsuba"
spp = 4
""")
    t0 = time.perf_counter()
    summary = generate(toml, out=tmp_path / "out", workers=2, progress=False)
    wall = time.perf_counter() - t0
    assert summary.done == 2 and len(summary.failed) == 2, summary.format()
    # two stopped renders in parallel, then two new workers for the quick runs: well under a minute
    assert wall < 1 + timeout_grace(1) + 40, wall
    with Manifest(tmp_path / "out") as m:
        failed = m.runs(algorithm="endless", status="failed")
        assert len(failed) == 2 and len(m.runs(algorithm="quick", status="done")) == 2
        for r in failed:
            assert "took longer than timeout = 1 s" in r["error"] and "Raise timeout" in r["error"], r["error"]
    toml.write_text(toml.read_text().replace("timeout = 1", "timeout = 0"))
    with pytest.raises(StudyError, match=r"algorithm\[0\]\.timeout = 0 must be a finite positive number"):
        generate(toml, out=tmp_path / "other", workers=1, progress=False)
