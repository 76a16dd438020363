"""`lterror generate` against hostile folders, full and read-only disks, killed processes and damaged
runs (issue 10, the generation side). Real runs of the command backend with a small script as the
renderer: a Python process per run that writes a PFM of noise from its seed (about 20 ms)."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from study_checks import LTERROR, check_complete

from lterror.errors import StudyError
from lterror.io import read_image
from lterror.io.atomic import atomic_write_bytes, sweep_partials
from lterror.manifest import Manifest
from lterror.naming import pair_path
from lterror.runner import derive_seed, generate

# deterministic noise from the seed: a re-rendered run is bit-identical to the first one
RENDERER = """
import random, struct, sys
seed, spp, out, w, h = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
rng = random.Random(seed)
with open(out, "wb") as fh:
    fh.write(b"PF\\n%d %d\\n-1.0\\n" % (w, h) + struct.pack("<%df" % (3 * w * h), *(rng.random() for _ in range(3 * w * h))))
"""

# a renderer that is a shell script: it starts a grandchild, records both pids, and hangs while
# the file `hang` exists beside it
SHELL_RENDERER = """#!/bin/bash
sleep 300 &
echo "$$ $!" > "pids-$1.tmp" && mv "pids-$1.tmp" "pids-$1.txt"
if [ -e hang ]; then wait; fi
exec "$PYTHON" -S render.py "$@"
"""


def _study(root: Path, *, runs: int = 4, size: int = 8, shell: bool = False, seed: int = 3) -> Path:
    """A command-renderer study in ``root``: render.py (and render.sh) beside the study file."""
    (root / "render.py").write_text(RENDERER)
    (root / "scene.txt").write_text("a scene\n")
    if shell:
        (root / "render.sh").write_text(SHELL_RENDERER)
        command = ["/bin/bash", "render.sh"]
    else:
        command = [sys.executable, "-S", "render.py"]
    command += ["{seed}", "{spp}", "{out}", "{width}", "{height}"]
    toml = root / "study.toml"
    toml.write_text(f"""
name = "reliability"
seed = {seed}
runs = {runs}
retries = 0
resolution = [{size}, {size}]
[[scene]]
name = "s"
file = "scene.txt"
[[algorithm]]
name = "pt"
renderer = "command"
spp = 2
output = "pfm"
env = {{ PYTHON = "{sys.executable}" }}
command = [{", ".join(f'"{a}"' for a in command)}]
""")
    return toml


def _cli(*args: str, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([LTERROR, *args], capture_output=True, text=True, timeout=timeout, env=env,
                          stdin=subprocess.DEVNULL)


def _one_error_line(proc: subprocess.CompletedProcess) -> str:
    said = proc.stdout + proc.stderr
    assert proc.returncode == 2, said
    assert "Traceback" not in said, said
    errors = [ln for ln in said.splitlines() if ln.startswith("lterror: error:")]
    assert len(errors) == 1, said
    return errors[0]


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for a parent that does not reap it is dead)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


def _wait_for(condition, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"not within {timeout} s: {what}"
        time.sleep(0.02)


def _dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def _remount(path: Path, options: str) -> None:
    """Change a mount of the ``mounts`` fixture (tests/conftest.py): rw again, or a new size."""
    subprocess.run(["mount", "-o", f"remount,{options}", str(path)], check=True, capture_output=True)


# --- item 4: read-only studies and full disks ---------------------------------------------------


@pytest.mark.slow
def test_a_study_on_a_read_only_mount_is_read_and_analysed(tmp_path, mounts):
    """Readers open the manifest read-only: on a read-only mount (cleanly closed: immutable; with a
    -wal file a killed writer left: its log is read), `lterror analyze` works and no message ever
    says to remove the manifest; `generate` there says the folder is read-only."""
    toml = _study(tmp_path, runs=3)
    mnt = mounts.tmpfs(tmp_path / "mnt", size="4m")
    out = mnt / "study"
    assert generate(toml, out=out, workers=1, progress=False).ok
    mounts.read_only(mnt)
    assert os.statvfs(out).f_flag & os.ST_RDONLY
    with Manifest(out) as m:
        assert [r["idx"] for r in m.runs()] == [0, 1, 2]
    proc = _cli("analyze", str(out), "--out", str(tmp_path / "desc"))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (tmp_path / "desc" / f"{pair_path('s', 'pt')}.json").is_file()
    line = _one_error_line(_cli("generate", str(toml), "--out", str(out), "--no-progress"))
    assert ".lterror.lock" in line and "read-only" in line and "remove" not in line

    # a writer killed after a commit leaves manifest.sqlite-wal (and -shm) behind
    _remount(mnt, "rw")
    killed = ("import os, sys\nfrom lterror.manifest import Manifest\nm = Manifest(sys.argv[1], create=True)\n"
              "m.record_run(scene='s', algorithm='pt', idx=7, seed=12345, path='x.exr', status='failed', "
              "error='late')\nos._exit(0)\n")
    subprocess.run([sys.executable, "-c", killed, str(out)], check=True)
    assert (out / "manifest.sqlite-wal").stat().st_size > 0
    mounts.read_only(mnt)
    with Manifest(out) as m:  # the row only the -wal file holds is there
        assert [r["idx"] for r in m.runs(status="failed")] == [7]


@pytest.mark.parametrize("runs,size,where", [(64, 32, "manifest.sqlite: could not write the study manifest"),
                                             (4, 128, ".exr: the disk is full")],
                         ids=["the manifest fills it", "a run does not fit"])
@pytest.mark.slow
def test_a_full_disk_stops_generate_with_one_line_and_a_resume_finishes(tmp_path, mounts, runs, size, where):
    """A 200 KB tmpfs fills up during generate: one line naming the file and "free disk space",
    exit 2, no traceback; with more space the same command finishes the study and every run is
    there once, with its own seed. Which write fills it is made certain, not left to the order in
    which workers and manifest commits happen to reach the disk: for the manifest, the runs go to a
    roomy tmpfs mounted at ``runs/`` (64 commits of the manifest's log are what no longer fit); for
    a run, every run is 196 KB, so the first image does not fit."""
    toml = _study(tmp_path, runs=runs, size=size)
    out = mounts.tmpfs(tmp_path / "mnt", size="200k") / "study"
    if where.startswith("manifest"):
        mounts.tmpfs(out / "runs", size="8m")
    line = _one_error_line(_cli("generate", str(toml), "--out", str(out), "--no-progress", "--workers", "2"))
    assert "free disk space" in line and str(out) in line and where in line, line
    with Manifest(out) as m:
        assert len(m.runs()) < runs
    _remount(out.parent, "size=8m")
    proc = _cli("generate", str(toml), "--out", str(out), "--no-progress", "--workers", "2")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    check_complete(out, algorithms=("pt",), runs=runs, study_seed=3, shape=(size, size, 3))


# --- item 5: symbolic links -----------------------------------------------------------------------


def test_a_symlinked_lock_file_is_not_followed(tmp_path):
    toml = _study(tmp_path)
    precious = tmp_path / "precious.txt"
    precious.write_text("mine\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / ".lterror.lock").symlink_to(precious)
    with pytest.raises(StudyError, match=r"\.lterror\.lock is a symbolic link.*choose another --out"):
        generate(toml, out=out, progress=False)
    assert precious.read_text() == "mine\n" and (out / ".lterror.lock").is_symlink()
    assert sorted(p.name for p in out.iterdir()) == [".lterror.lock"]  # nothing else was made
    (out / ".lterror.lock").unlink()
    os.mkfifo(out / ".lterror.lock")
    with pytest.raises(StudyError, match=r"\.lterror\.lock is not a regular file"):
        generate(toml, out=out, progress=False)


def test_temporary_files_are_created_exclusively(tmp_path, monkeypatch):
    """The writer gets a temporary name only after lterror created the file itself (O_EXCL and
    O_NOFOLLOW): a link planted at that name is never written through."""
    import lterror.io.atomic as atomic

    victim = tmp_path / "victim.txt"
    victim.write_text("mine\n")
    planted = tmp_path / ".x.json.1-0123abcd.partial"
    planted.symlink_to(victim)
    monkeypatch.setattr(atomic, "temp_name_for", lambda path: planted)
    with pytest.raises(FileExistsError):
        atomic_write_bytes(tmp_path / "x.json", b"data")
    assert victim.read_text() == "mine\n" and not (tmp_path / "x.json").exists()


def test_sweep_removes_only_dead_writers_partials_and_never_follows_links(tmp_path):
    runs = tmp_path / "runs" / "s" / "pt"
    runs.mkdir(parents=True)
    dead, live = _dead_pid(), os.getpid()
    leftover = runs / f".00000_seed1.exr.{dead}-0123abcd.partial"
    kept = [runs / f".00001_seed2.exr.{live}-0123abcd.partial",  # its writer is alive
            runs / "notes.partial", runs / ".notes.partial", runs / f".x.{dead}-0123abcd.partial.txt"]
    for p in [leftover, *kept]:
        p.write_text("x")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    foreign = elsewhere / f".data.{dead}-0123abcd.partial"
    foreign.write_text("the user's")
    (tmp_path / "runs" / "linked").symlink_to(elsewhere)
    (runs / f".link.{dead}-0123abcd.partial").symlink_to(foreign)
    assert sweep_partials(tmp_path / "runs") == [leftover]
    assert all(p.exists() for p in kept) and foreign.read_text() == "the user's"
    (tmp_path / "runs2").symlink_to(elsewhere)
    assert sweep_partials(tmp_path / "runs2") == [] and foreign.exists()


@pytest.mark.parametrize("link", ["runs", "runs/s", "runs/s/pt"])
def test_a_symlinked_runs_or_pair_folder_is_refused(tmp_path, link):
    toml = _study(tmp_path)
    out = tmp_path / "out"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    foreign = elsewhere / f".data.{_dead_pid()}-0123abcd.partial"
    foreign.write_text("the user's")
    (out / link).parent.mkdir(parents=True, exist_ok=True)
    (out / link).symlink_to(elsewhere)
    with pytest.raises(StudyError, match=rf"{out / link} is a symbolic link.*choose another --out"):
        generate(toml, out=out, progress=False)
    assert sorted(p.name for p in elsewhere.iterdir()) == [foreign.name]


# --- item 6: no renderer outlives generate --------------------------------------------------------


def _pids(root: Path) -> list[int]:
    files = sorted(root.glob("pids-*.txt"))
    return [int(x) for x in files[0].read_text().split()] if files else []


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
@pytest.mark.slow
def test_renderers_die_with_generate(tmp_path, sig):
    """A shell-script renderer with a grandchild, killed with `generate`: both die within
    seconds and the worker removes its temporary folder; the next start removes the folders of
    dead workers only, and finishes the study."""
    toml = _study(tmp_path, runs=2, shell=True)
    (tmp_path / "hang").touch()
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = dict(os.environ, TMPDIR=str(tmp))
    out = tmp_path / "out"
    proc = subprocess.Popen([LTERROR, "generate", str(toml), "--out", str(out), "--workers", "1", "--no-progress"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        _wait_for(lambda: len(_pids(tmp_path)) == 2 or proc.poll() is not None, 60, "the renderer to start")
        assert proc.poll() is None, proc.stderr.read().decode()
        renderer, grandchild = _pids(tmp_path)
        assert _alive(renderer) and _alive(grandchild)
        assert len(list(tmp.glob("lterror-cmd-*"))) == 1
        os.kill(proc.pid, sig)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    _wait_for(lambda: not _alive(renderer) and not _alive(grandchild), 10, "the renderer and its child to die")
    _wait_for(lambda: not list(tmp.glob("lterror-cmd-*")), 10, "the worker to remove its temporary folder")

    # a worker killed too hard to clean up left a folder; another, of a live process, is someone's
    dead = tmp / f"lterror-cmd-{_dead_pid()}-abcd1234"
    live = tmp / f"lterror-cmd-{os.getpid()}-abcd1234"
    for d in (dead, live):
        d.mkdir()
        (d / "run_seed1.pfm").write_text("x")
    (tmp_path / "hang").unlink()
    done = _cli("generate", str(toml), "--out", str(out), "--workers", "1", "--no-progress", env=env)
    assert done.returncode == 0, done.stdout + done.stderr
    assert not dead.exists() and (live / "run_seed1.pfm").is_file()
    assert [p.name for p in tmp.iterdir()] == [live.name]
    check_complete(out, algorithms=("pt",), runs=2, study_seed=3, shape=(8, 8, 3))


def test_a_timed_out_or_finished_renderer_leaves_no_process(tmp_path):
    """The command backend's own timeout kills the renderer's whole process group, and a renderer
    that exits leaving a child behind (holding its output) neither stalls the run nor leaves it."""
    from lterror.errors import RenderError
    from lterror.render.command import CommandBackend

    _study(tmp_path, shell=True)
    algo = {"command": ["/bin/bash", "render.sh", "{seed}", "{spp}", "{out}", "4", "4"], "output": "pfm",
            "env": {"PYTHON": sys.executable}}
    (tmp_path / "hang").touch()
    b = CommandBackend()
    b.prepare(tmp_path / "scene.txt", {**algo, "timeout": 1}, resolution=(4, 4), threads=1)
    t0 = time.perf_counter()
    with pytest.raises(RenderError, match="longer than timeout = 1 s"):
        b.render(seed=1, spp=1)
    assert time.perf_counter() - t0 < 5
    _wait_for(lambda: not any(_alive(p) for p in _pids(tmp_path)), 5, "the renderer and its child to die")
    b.close()
    (tmp_path / "pids-1.txt").unlink()
    (tmp_path / "hang").unlink()
    b = CommandBackend()
    b.prepare(tmp_path / "scene.txt", algo, resolution=(4, 4), threads=1)
    t0 = time.perf_counter()
    r = b.render(seed=1, spp=1)
    assert r.image.shape == (4, 4, 3) and time.perf_counter() - t0 < 5  # not the child's 300 s
    _wait_for(lambda: not any(_alive(p) for p in _pids(tmp_path)), 5, "the child it left to die")
    tmp = Path(b._tmp.name)
    b.close()
    assert not tmp.exists()


def test_closing_the_executor_stops_a_busy_command_renderer(tmp_path):
    """Ctrl-C or an error in the caller closes the executor while a worker renders: the worker is
    stopped with SIGTERM and kills its renderer's process group before it exits."""
    from lterror.executors import Job, LocalExecutor, Task
    from lterror.study import load_study

    study = load_study(_study(tmp_path, shell=True))
    (tmp_path / "hang").touch()
    scene, algo = study.pairs()[0]
    ex = LocalExecutor(1)
    try:
        ex.register(Job(key="j", renderer="command", scene=scene, algorithm=algo.options, resolution=(8, 8),
                        threads=1))
        ex.submit(Task(job="j", seed=1, spp=1))
        ex._dispatch()
        _wait_for(lambda: len(_pids(tmp_path)) == 2, 60, "the renderer to start")
    finally:
        t0 = time.perf_counter()
        ex.close()
    assert time.perf_counter() - t0 < 5
    _wait_for(lambda: not any(_alive(p) for p in _pids(tmp_path)), 5, "the renderer and its child to die")


# --- item 9: damaged done runs --------------------------------------------------------------------


def _corrupt_middle(p: Path) -> None:
    data = bytearray(p.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 600] = b"\xff" * 600
    p.write_bytes(bytes(data))


def test_damaged_done_runs_are_rendered_again_with_their_seeds(tmp_path):
    """A truncated run (size differs from the manifest's) is found by every resume, a run
    overwritten in the middle (same size, sound header) by `--verify`; both are rendered again
    with their own seeds, bit-identical to the first renders, and the study analyses."""
    toml = _study(tmp_path, runs=4, size=16)
    out = tmp_path / "out"
    assert generate(toml, out=out, workers=2, progress=False).ok
    with Manifest(out) as m:
        rows = m.runs()
    assert all(r["bytes"] == (out / r["path"]).stat().st_size for r in rows)
    first = {r["idx"]: read_image(out / r["path"]) for r in rows}
    cut, overwritten = out / rows[0]["path"], out / rows[1]["path"]
    os.truncate(cut, 100)
    _corrupt_middle(overwritten)

    again = generate(toml, out=out, workers=2, progress=False)
    assert again.ok and again.rendered == 1 and [d["idx"] for d in again.damaged] == [0]
    assert "100 bytes" in again.damaged[0]["problem"]
    assert "1 done run(s) were missing or damaged (size or header) and rendered again" in again.format()
    assert np.array_equal(read_image(cut), first[0])

    proc = _cli("generate", str(toml), "--out", str(out), "--verify", "--no-progress")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 done run(s) were missing or damaged (size, header or full decode)" in proc.stdout, proc.stdout
    assert "#1 (seed" in proc.stdout and "does not decode" in proc.stdout
    assert np.array_equal(read_image(overwritten), first[1])
    rows2 = check_complete(out, algorithms=("pt",), runs=4, study_seed=3, shape=(16, 16, 3))
    assert [r["seed"] for r in rows2] == [derive_seed(3, 0, i) for i in range(4)]
    assert generate(toml, out=out, progress=False, verify=True).rendered == 0  # nothing left to repair
    proc = _cli("analyze", str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_a_manifest_from_before_sizes_were_recorded(tmp_path):
    """Old manifests (no runs.bytes) stay readable; a resume adds the column and still finds a
    truncated run (its header's line offsets point past the end)."""
    toml = _study(tmp_path, runs=3, size=16)
    out = tmp_path / "out"
    assert generate(toml, out=out, workers=1, progress=False).ok
    with sqlite3.connect(out / "manifest.sqlite") as db:
        db.execute("ALTER TABLE runs DROP COLUMN bytes")
    with Manifest(out) as m:
        rows = m.runs()
    assert len(rows) == 3 and "bytes" not in rows[0]
    victim = out / rows[2]["path"]
    os.truncate(victim, victim.stat().st_size - 10)
    again = generate(toml, out=out, workers=1, progress=False)
    assert again.ok and [d["idx"] for d in again.damaged] == [2] and "cut off" in again.damaged[0]["problem"]
    with Manifest(out) as m:
        assert [r["bytes"] for r in m.runs()][2] == victim.stat().st_size


# --- item 10: renderers that are not installed ----------------------------------------------------

UNAVAILABLE = """
import sys
sys.modules[{module!r}] = None  # the import fails for real, as without the package
from lterror.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("module,words", [("pyluxcore", "pip install pyluxcore==2.11.2 --no-deps"),
                                           ("mitsuba", "pip install 'mitsuba>=3.5'")])
def test_a_missing_renderer_is_one_message_before_anything_renders(tmp_path, module, words):
    """`lterror demo` needs Mitsuba and LuxCore: without one of them it stops at the study with
    the install command, before a worker starts or a file is written."""
    proc = subprocess.run([sys.executable, "-c", UNAVAILABLE.format(module=module), "demo", "--quick", "--out",
                           str(tmp_path / "demo"), "--no-report"], capture_output=True, text=True, timeout=120)
    line = _one_error_line(proc)
    assert "renderer = " in line and "is not available here" in line and words in line, line
    assert sorted(p.name for p in (tmp_path / "demo").iterdir()) == ["study.toml"]
