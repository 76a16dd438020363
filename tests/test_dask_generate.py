"""Generation on a real Dask cluster (distributed.LocalCluster, 2 single-threaded worker processes):
the same seeds and images as the local executor, a worker SIGKILLed mid-study, the client killed and
resumed, a hung render stopped by its timeout."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from lterror.io import read_image
from lterror.manifest import Manifest, network_filesystem
from lterror.runner import generate
from study_checks import LTERROR, check_complete, done_count

BUDGET_SECONDS = 75.0

STUDY = """
name = "on dask"
seed = 7
runs = {runs}
resolution = [{size}, {size}]
[[scene]]
name = "cornell"
[[algorithm]]
name = "pt"
renderer = "mitsuba"
integrator = "path"
max_depth = 4
spp = {spp}
"""


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0") as cluster, \
            Client(cluster) as c:
        yield c


def _study(tmp_path: Path, *, runs: int, spp: int, size: int = 16, extra: str = "") -> Path:
    toml = tmp_path / "study.toml"
    toml.write_text(STUDY.format(runs=runs, spp=spp, size=size) + extra)
    return toml


def test_same_seeds_and_bit_identical_images_as_local(tmp_path, client):
    toml = _study(tmp_path, runs=6, spp=4)
    local = generate(toml, out=tmp_path / "local", workers=2, progress=False)
    dask = generate(toml, out=tmp_path / "dask", client=client, progress=False)
    assert local.ok and dask.ok and dask.workers == 2, dask.format()
    with Manifest(tmp_path / "local") as a, Manifest(tmp_path / "dask") as b:
        ra, rb = a.runs(status=None), b.runs(status=None)
    key = lambda r: (r["algorithm"], r["idx"])  # noqa: E731
    ra, rb = sorted(ra, key=key), sorted(rb, key=key)
    assert [(r["algorithm"], r["idx"], r["seed"], r["path"]) for r in ra] == \
        [(r["algorithm"], r["idx"], r["seed"], r["path"]) for r in rb]
    workers = {r["extra"]["worker"] for r in rb}
    assert workers <= set(client.nthreads()) and all(r["host"] and r["cpu_seconds"] > 0 for r in rb)
    for x, y in zip(ra, rb):
        assert np.array_equal(read_image(tmp_path / "local" / x["path"]), read_image(tmp_path / "dask" / y["path"]))
    # its analysis on the cluster equals its local analysis (the runs' seconds are this study's own)
    from lterror.analysis import analyze_study
    from descriptor_checks import assert_equal_descriptors

    pairs = list(zip(analyze_study(tmp_path / "dask"), analyze_study(tmp_path / "dask", client=client)))
    assert len(pairs) == 1
    for a, b in pairs:
        assert_equal_descriptors(a, b)
    # resume on the cluster: nothing to do, nothing rendered again
    again = generate(toml, out=tmp_path / "dask", client=client, progress=False)
    assert again.rendered == 0 and again.done == 6


def test_network_file_systems_get_the_rollback_journal(tmp_path):
    mounts = tmp_path / "mounts"
    mounts.write_text("/dev/sda1 / ext4 rw 0 0\nserver:/export /work/nfs nfs4 rw 0 0\n"
                      "lustre@tcp:/fs /scratch lustre rw 0 0\n")
    assert network_filesystem("/work/nfs/study", mounts=mounts)
    assert network_filesystem("/scratch", mounts=mounts)
    assert not network_filesystem("/work/nfsother", mounts=mounts)  # a prefix of a name is not a mount
    assert not network_filesystem("/home/me", mounts=mounts)
    with Manifest(tmp_path / "a", create=True, journal="delete") as m:
        assert m._db.execute("PRAGMA journal_mode").fetchone()[0] == "delete"
    with Manifest(tmp_path / "b", create=True) as m:  # a local disk here: WAL
        assert m.journal == ("delete" if network_filesystem(tmp_path) else "wal")


@pytest.mark.slow
def test_a_worker_sigkilled_mid_study_loses_and_doubles_no_run(tmp_path, client):
    """SIGKILL of the Dask worker process that is rendering: Dask runs its task again elsewhere with
    the same arguments (the same seed); every run is in the manifest once, done, with its seed."""
    toml = _study(tmp_path, runs=14, spp=256, size=32)
    out = tmp_path / "out"
    result: dict = {}
    thread = threading.Thread(target=lambda: result.update(s=generate(toml, out=out, client=client, progress=False)))
    thread.start()
    deadline = time.monotonic() + 120
    while done_count(out) < 2 and time.monotonic() < deadline and thread.is_alive():
        time.sleep(0.02)
    busy = [address for address, keys in client.processing().items() if keys]
    assert busy and done_count(out) < 14, "the study ended before a worker could be killed"
    pid = client.run(os.getpid, workers=busy[:1])[busy[0]]
    os.kill(pid, signal.SIGKILL)
    thread.join(timeout=180)
    summary = result["s"]
    assert summary.ok and summary.done == 14 and summary.rendered == 14, summary.format()
    # the killed render may have left a partial file: the next generate sweeps it and renders nothing
    again = generate(toml, out=out, client=client, progress=False)
    assert again.rendered == 0
    rows = check_complete(out, algorithms=("pt",), runs=14, study_seed=7, shape=(32, 32, 3))
    assert all(r["attempts"] == 1 for r in rows)
    assert pid not in client.run(os.getpid).values()  # the nanny started a new worker process


@pytest.mark.slow
def test_the_client_killed_mid_study_then_resumed_on_the_cluster_has_exactly_n_runs(tmp_path, client):
    toml = _study(tmp_path, runs=12, spp=128, size=32)
    out = tmp_path / "out"
    proc = subprocess.Popen([LTERROR, "generate", str(toml), "--out", str(out), "--dask", "local:2",
                             "--no-progress"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while done_count(out) < 2 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        assert proc.poll() is None and done_count(out) < 12, proc.stderr.read().decode()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    before = done_count(out)
    summary = generate(toml, out=out, client=client, progress=False)
    assert summary.ok and summary.skipped == before and summary.rendered == 12 - before, summary.format()
    check_complete(out, algorithms=("pt",), runs=12, study_seed=7, shape=(32, 32, 3))


@pytest.mark.slow
def test_a_hung_render_is_stopped_by_its_timeout_and_retried(tmp_path, client):
    """LuxCore at 10^8 spp (hours) with timeout = 0.5 s: each attempt's render process is killed
    about timeout + grace after the render began, on the worker, and the run is retried with the
    same seed (retries = 1: two attempts), then reported failed; the other algorithm's runs render."""
    from lterror.executors import timeout_grace

    toml = _study(tmp_path, runs=2, spp=4, extra='[[algorithm]]\nname = "endless"\nrenderer = "luxcore"\n'
                                                  'integrator = "path"\nspp = 100000000\ntimeout = 0.5\n')
    toml.write_text(toml.read_text().replace("runs = 2\n", "runs = 2\nretries = 1\n"))
    t0 = time.perf_counter()
    summary = generate(toml, out=tmp_path / "out", client=client, progress=False)
    wall = time.perf_counter() - t0
    assert summary.done == 2 and len(summary.failed) == 2, summary.format()
    assert all(f["attempts"] == 2 and "took longer than timeout = 0.5 s" in f["error"] for f in summary.failed)
    assert wall < 2 * (0.5 + timeout_grace(0.5)) + 40, wall
    with Manifest(tmp_path / "out") as m:
        rows = m.runs(algorithm="endless", status="failed")
        assert [r["attempts"] for r in rows] == [2, 2]
        assert {r["seed"] for r in rows} == {f["seed"] for f in summary.failed}


@pytest.mark.slow
def test_calibration_runs_on_every_worker_at_once(tmp_path, client):
    """``target_seconds`` on the cluster: each measurement is one render on each of the 2 workers at
    once (the runs' concurrency), and the runs then render at the calibrated spp."""
    toml = _study(tmp_path, runs=2, spp=4)
    toml.write_text(toml.read_text().replace("spp = 4\n", "target_seconds = 0.05\n"))
    summary = generate(toml, out=tmp_path / "out", client=client, progress=False)
    assert summary.ok, summary.format()
    (cal,) = summary.calibrations
    assert all(len(m["all"]) == 2 for m in cal["measurements"]), cal["measurements"]
    with Manifest(tmp_path / "out") as m:
        assert m.calibration("cornell", "pt")["workers"] == 2
        assert {r["spp"] for r in m.runs()} == {cal["spp"]}


def test_a_worker_that_cannot_see_the_run_folder_fails_the_task_as_unreachable(tmp_path, client):
    """A worker that joined after the start check and has no such folder: the task says so (the
    runner then stops the study with that message) instead of losing the run."""
    from lterror.executors import Job, Task
    from lterror.executors.dask import DaskExecutor
    from lterror.study import load_study

    study = load_study(_study(tmp_path, runs=2, spp=1))
    (scene, algorithm), = study.pairs()
    ex = DaskExecutor(client)
    try:
        ex.check_folder(tmp_path)  # every worker sees tmp_path: no error
        ex.register(Job(key="j", renderer="mitsuba", scene=scene, algorithm=algorithm.options,
                        resolution=(16, 16), threads=1))
        ex.submit(Task(job="j", seed=1, spp=1, out=str(tmp_path / "not-here" / "00000_seed1.exr")))
        (outcome,) = list(ex.as_completed())
    finally:
        ex.close()
    assert not outcome.ok and outcome.unreachable and "cannot see the study folder" in outcome.error
    assert outcome.worker in client.nthreads()
