"""The installed ``lterror`` script (``lterror.cli:run``): it ends the process without the
interpreter's teardown, and must still give what an ordinary exit gives: the exit status, every
line of stdout and stderr, the atexit functions, the threads that are not daemons."""

from __future__ import annotations

import os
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


def test_the_command_loads_numpy_with_one_blas_thread():
    # lterror's package and its command line load without numpy, so that the script can set up
    # OpenBLAS first; the user's own thread count is left alone
    code = ("import sys, os, lterror.cli\n"
            "assert 'numpy' not in sys.modules, 'lterror.cli loaded numpy'\n"
            "lterror.cli.one_blas_thread()\n"
            "import numpy\n"
            "from threadpoolctl import threadpool_info\n"
            "print(os.environ.get('OPENBLAS_NUM_THREADS'),"
            " [i['num_threads'] for i in threadpool_info() if i['internal_api'] == 'openblas'])\n")
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")}
    ours = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert ours.returncode == 0, ours.stderr
    assert ours.stdout.split(None, 1) == ["1", "[1]\n"]
    theirs = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                            env={**env, "OMP_NUM_THREADS": "3"})
    assert theirs.returncode == 0, theirs.stderr
    assert theirs.stdout.startswith("None ")  # not set over the user's OMP_NUM_THREADS


def test_the_package_names_load_on_first_use():
    code = ("import sys, lterror\n"
            "assert 'numpy' not in sys.modules\n"
            "import lterror.convergence, lterror.report.convergence\n"  # the module of the same name
            "assert callable(lterror.convergence) and lterror.convergence.__module__ == 'lterror.convergence'\n"
            "from lterror import analyze, load, Descriptor, winner_map, bias_map, InputError\n"
            "assert set(lterror.__all__) <= set(dir(lterror))\n"
            "try:\n    lterror.no_such_name\nexcept AttributeError as exc:\n    print(exc)\n")
    done = _python(code)
    assert done.returncode == 0, done.stderr
    assert "no attribute 'no_such_name'" in done.stdout
