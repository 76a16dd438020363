"""A study with Mitsuba PT and LuxCore PSSMLT on `caustic`: generate, SIGKILL, resume, analyse.

Real renders in real worker processes (`lterror generate` as a subprocess, killed with SIGKILL
once a few runs are done), then a resume in-process and `lterror analyze DIR` through the CLI.
"""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner
from study_checks import check_complete, generate_and_kill

from lterror.cli import main
from lterror.naming import pair_path
from lterror.runner import generate

RUNS = 6
RES = 24
# PSSMLT at rate 0.5 needs no burn-in (LuxCore's cooldown uses 0.5 anyway, docs/luxcore.md);
# 32 spp (above the metropolis minimum of 4) makes a run last long enough to be killed mid-study
STUDY = f"""
name = "pt vs pssmlt"
seed = 23
runs = {RUNS}
resolution = [{RES}, {RES}]
[[scene]]
name = "caustic"
[[algorithm]]
name = "pt"
renderer = "mitsuba"
max_depth = 6
spp = 256
[[algorithm]]
name = "pssmlt"
renderer = "luxcore"
sampler = "metropolis"
large_step_rate = 0.5
burnin_samples = 0
max_depth = 6
spp = 32
"""
ALGORITHMS = ("pt", "pssmlt")


@pytest.mark.slow
def test_pt_and_pssmlt_study_survives_sigkill_and_analyses(tmp_path):
    toml = tmp_path / "study.toml"
    toml.write_text(STUDY)
    out = tmp_path / "out"
    done = generate_and_kill(toml, out, after=3, timeout=60)
    assert 3 <= done < 2 * RUNS, done

    summary = generate(toml, out=out, progress=False, workers=2)
    assert summary.ok, summary.format()
    assert summary.skipped == done and summary.rendered == 2 * RUNS - done

    rows = check_complete(out, algorithms=ALGORITHMS, runs=RUNS, study_seed=23, shape=(RES, RES, 3))
    assert {r["renderer"] for r in rows} == {"mitsuba", "luxcore"}
    mlt = [r for r in rows if r["algorithm"] == "pssmlt"]
    assert all(r["extra"]["sampler"] == "metropolis" and r["extra"]["large_step_rate"] == 0.5
               and r["spp"] >= 32 for r in mlt), mlt[0]

    # `lterror analyze DIR` finds the manifest and writes one descriptor per algorithm
    res = CliRunner().invoke(main, ["analyze", str(out)])
    assert res.exit_code == 0, res.output
    for alg in ALGORITHMS:
        stem = out / "descriptors" / pair_path("caustic", alg)
        meta = json.loads(stem.with_suffix(".json").read_text())
        assert meta["n"] == RUNS and meta["mse"] > 0
        assert stem.with_suffix(".npz").is_file()
