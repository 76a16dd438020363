"""A study with Mitsuba PT and LuxCore PSSMLT on `caustic`: generate, SIGKILL, resume, analyse.

Real renders in real worker processes (`lterror generate` as a subprocess, killed with SIGKILL
once a few runs are done), then a resume in-process and `lterror analyze DIR` through the CLI.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import time
from pathlib import Path

from click.testing import CliRunner
from test_runner import LTERROR  # the installed `lterror` beside this interpreter

from lterror.cli import main
from lterror.io import read_image
from lterror.manifest import Manifest
from lterror.runner import derive_seed, generate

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


def _done_count(out: Path) -> int:
    try:
        with sqlite3.connect(out / "manifest.sqlite", timeout=1) as db:
            return db.execute("SELECT COUNT(*) FROM runs WHERE status = 'done'").fetchone()[0]
    except sqlite3.Error:  # not created yet, or locked by a writer
        return 0


def test_pt_and_pssmlt_study_survives_sigkill_and_analyses(tmp_path):
    toml = tmp_path / "study.toml"
    toml.write_text(STUDY)
    out = tmp_path / "out"
    proc = subprocess.Popen([LTERROR, "generate", str(toml), "--out", str(out), "--workers", "2",
                             "--no-progress"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    done = 0
    while time.monotonic() < deadline and proc.poll() is None and done < 3:
        time.sleep(0.05)
        done = _done_count(out)
    assert proc.poll() is None, proc.stderr.read().decode()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = _done_count(out)  # a worker may have finished one more before the kill landed
    assert 3 <= done < 2 * RUNS, done

    summary = generate(toml, out=out, progress=False, workers=2)
    assert summary.ok, summary.format()
    assert summary.skipped == done and summary.rendered == 2 * RUNS - done

    # exactly RUNS done runs per algorithm, each index once with its derived seed, no partials
    m = Manifest(out)
    rows = m.runs()
    assert all(r["status"] == "done" for r in rows)
    for pos, alg in enumerate(ALGORITHMS):
        mine = [r for r in rows if r["algorithm"] == alg]
        assert sorted(r["idx"] for r in mine) == list(range(RUNS))
        assert all(r["seed"] == derive_seed(23, pos, r["idx"]) for r in mine)
    assert len({r["seed"] for r in rows}) == len(rows) == 2 * RUNS
    assert {r["renderer"] for r in rows} == {"mitsuba", "luxcore"}
    mlt = [r for r in rows if r["algorithm"] == "pssmlt"]
    assert all(r["extra"]["sampler"] == "metropolis" and r["extra"]["large_step_rate"] == 0.5
               and r["spp"] >= 32 for r in mlt), mlt[0]
    m.close()
    files = sorted(p for p in (out / "runs").rglob("*") if p.is_file())
    assert sorted(p.relative_to(out).as_posix() for p in files) == sorted(r["path"] for r in rows)
    assert not list(out.rglob("*.partial"))
    for p in files:
        assert read_image(p).shape == (RES, RES, 3)

    # `lterror analyze DIR` finds the manifest and writes one descriptor per algorithm
    res = CliRunner().invoke(main, ["analyze", str(out)])
    assert res.exit_code == 0, res.output
    for alg in ALGORITHMS:
        meta = json.loads((out / "descriptors" / f"caustic--{alg}.json").read_text())
        assert meta["n"] == RUNS and meta["mse"] > 0
        assert (out / "descriptors" / f"caustic--{alg}.npz").is_file()
