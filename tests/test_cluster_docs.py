"""docs/cluster.md's SLURMCluster configuration is valid for the dask-jobqueue lterror is tested with:
it builds, and its job script reserves one core for one single-threaded worker under a nanny (no
batch scheduler exists here, so the script is not submitted)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "cluster.md"


def documented_config() -> str:
    text = DOC.read_text(encoding="utf-8")
    block = re.search(r"<!-- slurm-config -->\s*```python\n(.*?)```\s*<!-- /slurm-config -->", text, re.S)
    assert block, "docs/cluster.md lost its marked SLURMCluster block"
    return block.group(1)


def test_the_documented_slurm_cluster_builds_a_one_core_one_thread_job_script(tmp_path):
    pytest.importorskip("dask_jobqueue")
    import dask

    code = documented_config()
    # SLURMCluster creates its log directory at once: here, not the documented shared one
    assert '"/shared/dask-logs"' in code
    code = code.replace('"/shared/dask-logs"', repr(str(tmp_path / "logs")))
    namespace: dict = {}
    # the scheduler it starts listens on this machine's loopback only; nothing is submitted
    with dask.config.set({"jobqueue.slurm.scheduler-options": {"host": "127.0.0.1", "dashboard_address": "127.0.0.1:0"}}):
        exec(compile(code, str(DOC), "exec"), namespace)
    cluster = namespace["cluster"]
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    directives = [line for line in script.splitlines() if line.startswith("#SBATCH")]
    assert "#SBATCH -n 1" in directives and "#SBATCH --cpus-per-task=1" in directives, script
    assert any(d.startswith("#SBATCH -t 04:00:00") for d in directives)
    command = script.strip().splitlines()[-1]
    assert "distributed.cli.dask_worker" in command and "--nanny" in command, command
    threads = re.findall(r"--nthreads (\d+)", command)
    assert threads and set(threads) == {"1"}, command  # one render at a time per worker
    assert "--nworkers" not in command or "--nworkers 1" in command
    assert "--local-directory $TMPDIR" in command
