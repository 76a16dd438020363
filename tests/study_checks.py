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


#: a `command` renderer that shuts a study's end: it waits until its gate file exists, then writes
#: an RGB PFM of noise from its seed (argv: seed, spp (unused), out, width, height, gate)
GATE_SCRIPT = """
import os, random, struct, sys, time
seed, out, w, h, gate = int(sys.argv[1]), sys.argv[3], int(sys.argv[4]), int(sys.argv[5]), sys.argv[6]
deadline = time.monotonic() + 600
while not os.path.exists(gate):
    if time.monotonic() > deadline:
        sys.exit("the gate was never opened")
    time.sleep(0.02)
rng = random.Random(seed)
with open(out, "wb") as fh:
    fh.write(b"PF\\n%d %d\\n-1.0\\n" % (w, h) + struct.pack("<%df" % (3 * w * h), *(rng.random() for _ in range(3 * w * h))))
"""


def gate_algorithm(folder: Path, name: str = "gate") -> tuple[str, Path]:
    """An ``[[algorithm]]`` table (TOML) whose runs wait for a gate file, and that file's path.

    Put it last in a study: its runs are submitted after every other algorithm's, so while the gate
    is shut the study cannot end (with K workers at most K gated runs are in progress), and
    :func:`generate_and_kill` cannot miss the moment to kill. Its scene must be a file (``command``
    renders no built-in scene); the script ignores it."""
    script = folder / "gate_renderer.py"
    script.write_text(GATE_SCRIPT)
    gate = folder / "gate.open"
    table = f"""
[[algorithm]]
name = "{name}"
renderer = "command"
output = "pfm"
spp = 1
command = ["{sys.executable}", "-S", "{script}", "{{seed}}", "{{spp}}", "{{out}}", "{{width}}", "{{height}}", "{gate}"]
"""
    return table, gate


def generate_and_kill(toml: Path, out: Path, *, after: int, gate: Path | None = None, timeout: float = 90) -> int:
    """Run `lterror generate` in a process, SIGKILL it once ``after`` runs are done; the done count.

    With ``gate`` (from :func:`gate_algorithm`, whose table is the study's last) the study cannot
    end before the kill, however slowly this process polls: the kill comes after the deterministic
    event "``after`` runs are done", and before the gated runs; the gate is opened afterwards (so a
    resume renders them). Without a gate the study may end before a poll sees ``after`` runs done
    on a loaded machine (then the assertion here fails)."""
    proc = subprocess.Popen([LTERROR, "generate", str(toml), "--out", str(out), "--workers", "2",
                             "--no-progress"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + (timeout if gate is None else max(timeout, 600))
    try:
        while time.monotonic() < deadline and proc.poll() is None and done_count(out) < after:
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read().decode()
        assert done_count(out) >= after, f"fewer than {after} runs done after {timeout} s"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if gate is not None:
            gate.touch()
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
    on_disk, recorded = sorted(p.relative_to(out).as_posix() for p in files), sorted(r["path"] for r in rows)
    assert on_disk == recorded, (sorted(set(on_disk) - set(recorded)), sorted(set(recorded) - set(on_disk)))
    assert not list(out.rglob("*.partial"))
    for p in files:
        assert read_image(p).shape == shape
    return rows
