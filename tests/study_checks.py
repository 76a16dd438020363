"""Helpers shared by the tests that kill a real `lterror generate` and check the study after resume."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

from lterror.io import read_image
from lterror.manifest import Manifest
from lterror.runner import derive_seed

#: the installed `lterror` beside this interpreter
LTERROR = str(Path(sys.executable).with_name("lterror"))


def done_count(out: Path) -> int:
    """Done runs in a study's manifest (0 while it does not exist yet or is locked by a writer)."""
    try:
        with sqlite3.connect(out / "manifest.sqlite", timeout=1) as db:
            return db.execute("SELECT COUNT(*) FROM runs WHERE status = 'done'").fetchone()[0]
    except sqlite3.Error:
        return 0


def generate_and_kill(toml: Path, out: Path, *, after: int, timeout: float = 90) -> int:
    """Run `lterror generate` in a process, SIGKILL it once ``after`` runs are done; the done count."""
    proc = subprocess.Popen([LTERROR, "generate", str(toml), "--out", str(out), "--workers", "2",
                             "--no-progress"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None and done_count(out) < after:
        time.sleep(0.05)
    assert proc.poll() is None, proc.stderr.read().decode()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    return done_count(out)  # a worker may have finished one more before the kill landed


def check_complete(out: Path, *, algorithms: tuple[str, ...], runs: int, study_seed: int,
                   shape: tuple[int, int, int]) -> list[dict]:
    """Exactly ``runs`` done runs per algorithm, each index once with its derived seed, all seeds
    unique, the files on disk exactly the manifest's, no partial file, every EXR readable."""
    m = Manifest(out)
    rows = m.runs(status=None)
    m.close()
    assert all(r["status"] == "done" for r in rows)
    for pos, alg in enumerate(algorithms):
        mine = [r for r in rows if r["algorithm"] == alg]
        assert sorted(r["idx"] for r in mine) == list(range(runs))
        assert all(r["seed"] == derive_seed(study_seed, pos, r["idx"]) for r in mine)
    assert len({r["seed"] for r in rows}) == len(rows) == runs * len(algorithms)
    files = sorted(p for p in (out / "runs").rglob("*") if p.is_file())
    assert sorted(p.relative_to(out).as_posix() for p in files) == sorted(r["path"] for r in rows)
    assert not list(out.rglob("*.partial"))
    for p in files:
        assert read_image(p).shape == shape
    return rows
