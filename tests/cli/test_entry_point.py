"""The installed ``lterror`` script (``lterror.cli:run``): it ends the process without the
interpreter's teardown, and must still give what an ordinary exit gives: the exit status, every
line of stdout and stderr, the atexit functions, the threads that are not daemons."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from lterror.io.images import write_exr

LTERROR = Path(sys.executable).with_name("lterror")


def _python(code: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120)


def test_the_script_is_run():
    assert "from lterror.cli import run" in LTERROR.read_text()


def test_exit_status_and_output_of_a_success_and_of_an_error(tmp_path):
    ok = subprocess.run([str(LTERROR), "--version"], capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0 and "lterror, version" in ok.stdout
    bad = subprocess.run([str(LTERROR), "analyze", str(tmp_path / "missing")], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2
    assert "missing" in bad.stderr and "Traceback" not in bad.stderr
    usage = subprocess.run([str(LTERROR), "analyze", "--no-such-option"], capture_output=True, text=True, timeout=120)
    assert usage.returncode == 2 and "No such option" in usage.stderr


def test_a_whole_analysis_reaches_its_files_and_its_summary(tmp_path):
    rng = np.random.default_rng(3)
    for i in range(6):
        write_exr(tmp_path / "runs" / f"r{i}_sampleBudget_4_timeBudget_0.5.exr",
                  rng.uniform(0.5, 1.5, (16, 16, 3)).astype(np.float32))
    res = subprocess.run([str(LTERROR), "analyze", str(tmp_path / "runs"), "--out", str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "descriptors written to" in res.stdout  # the summary's last line, flushed
    assert (tmp_path / "out" / "runs.json").stat().st_size > 0
    assert (tmp_path / "out" / "runs.npz").stat().st_size > 0


def test_atexit_functions_and_threads_that_are_not_daemons_are_waited_for():
    code = """
import atexit, sys, threading, time
atexit.register(lambda: print("atexit ran", flush=False))
def late():
    time.sleep(0.3)
    print("thread ended", flush=False)
threading.Thread(target=late).start()
sys.argv = ["lterror", "--version"]
from lterror.cli import run
run()
print("not reached")
"""
    res = _python(code)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert lines[0].startswith("lterror, version")
    assert lines[1:] == ["thread ended", "atexit ran"]  # the interpreter's order: threads, then atexit


def test_a_non_integer_exit_is_left_to_python():
    code = """
import sys
import lterror.cli
def main():
    raise SystemExit("a message for the user")
lterror.cli.main = main
lterror.cli.run()
"""
    res = _python(code)
    assert res.returncode == 1 and "a message for the user" in res.stderr
