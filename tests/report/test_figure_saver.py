"""The report's figures saved on worker processes (``FigureSaver``): the same files as saving them
all in one process, a worker's error raised as saving here raises it, a worker that dies does
not lose its figure, and a caller's script without a ``__main__`` guard is never run again."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import pytest

from lterror.report import html
from lterror.report._style import FigureSaver, plt, save_formats


def _figure(value: float = 1.0):
    fig, ax = plt.subplots(figsize=(2, 1.5))
    ax.plot([0, 1, 2], [0, value, 0])
    ax.set_title(f"value {value}")
    return fig


def _ready(saver: FigureSaver, timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with saver._lock:
            if saver._state and all(s == "idle" for s in saver._state.values()):
                return
        time.sleep(0.02)
    raise AssertionError("the worker did not start")


def test_a_report_on_workers_writes_the_same_figures(report_data, tmp_path):
    one = html.report(report_data["root"] / "other", out=tmp_path / "one", workers=1)
    two = html.report(report_data["root"] / "other", out=tmp_path / "two", workers=2)
    files = sorted(p.relative_to(one.parent) for p in (one.parent / "figures").rglob("*") if p.is_file())
    assert files and files == sorted(p.relative_to(two.parent) for p in (two.parent / "figures").rglob("*")
                                     if p.is_file())
    compared = 0
    for rel in files:
        if rel.suffix in (".png", ".pdf"):  # an SVG's ids are random in every save
            assert (one.parent / rel).read_bytes() == (two.parent / rel).read_bytes(), rel
            compared += 1
    assert compared >= 10
    page = two.read_text()
    assert page.count("data:image/") == one.read_text().count("data:image/") > 5


def test_figures_go_to_the_worker_and_come_back_complete(tmp_path):
    with FigureSaver(2) as saver:
        assert len(saver._state) == 1  # one worker beside this process
        _ready(saver)
        paths = [saver.save(_figure(v), tmp_path / f"f{i}", (".png", ".pdf")) for i, v in enumerate((1, 2, 3, 4))]
        saver.finish()
    for pair in paths:
        assert pair[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and pair[1].read_bytes()[:5] == b"%PDF-"
    reference = save_formats(_figure(4), tmp_path / "here", (".png",))[0]
    assert paths[3][0].read_bytes() == reference.read_bytes()


def test_a_worker_error_is_raised_as_saving_here_raises_it(tmp_path):
    (tmp_path / "a-file").write_text("not a folder")
    with pytest.raises(OSError) as here:
        save_formats(_figure(), tmp_path / "a-file" / "fig", (".png",))
    with FigureSaver(2) as saver:
        _ready(saver)
        saver.save(_figure(), tmp_path / "a-file" / "fig", (".png",))
        with pytest.raises(OSError) as there:
            saver.finish()
    assert type(there.value) is type(here.value)
    assert "a-file" in str(there.value)


def test_the_figure_of_a_worker_that_died_is_saved_here(tmp_path):
    with FigureSaver(2) as saver:
        _ready(saver)
        worker = next(iter(saver._state))
        saver.save(_figure(1), tmp_path / "given", (".png",))
        worker.proc.kill()
        saver.save(_figure(2), tmp_path / "after", (".png",))
        saver.finish()
        assert not saver._state  # the dead worker is gone
    assert (tmp_path / "given.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "after.png").read_bytes()[:4] == b"\x89PNG"


def test_one_worker_means_this_process_alone(tmp_path):
    with FigureSaver(1) as saver:
        assert not saver._state and saver._thread is None
        (path,) = saver.save(_figure(), tmp_path / "f", (".png",))
        assert path.is_file()  # saved at once
        saver.finish()


def test_a_figure_that_does_not_pickle_is_saved_here(tmp_path):
    fig = _figure()
    fig.axes[0].xaxis.set_major_formatter(plt.FuncFormatter(lambda v, _pos: f"{v:g}"))
    with FigureSaver(2) as saver:
        _ready(saver)
        (path,) = saver.save(fig, tmp_path / "lambda", (".png",))
        assert path.is_file()  # not waiting for a worker: saved here
        saver.finish()


def test_a_script_without_a_main_guard_is_not_run_again(report_data, tmp_path):
    # multiprocessing's spawn and forkserver would import this script again in each worker
    script = tmp_path / "make_report.py"
    script.write_text(textwrap.dedent(f"""
        import lterror.report.html as html
        print("script ran")
        html.report({str(report_data["root"] / "other")!r}, out={str(tmp_path / 'out')!r}, workers=2)
        print("report done")
    """))
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=600,
                         cwd=tmp_path, env=dict(os.environ))
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines() == ["script ran", "report done"]
    assert "Traceback" not in res.stderr
    assert (tmp_path / "out" / "index.html").is_file()


def test_the_workers_end_with_the_saver():
    saver = FigureSaver(3)
    procs = [w.proc for w in saver._state]
    assert len(procs) == 2
    started = time.monotonic()
    saver.close()  # still starting: killed, not waited for
    assert time.monotonic() - started < 5
    assert all(proc.poll() is not None for proc in procs)
    assert saver._thread is None


def test_a_worker_warning_is_given_here(tmp_path):
    # a glyph the font lacks warns while the figure is drawn, in whichever process saves it
    def glyph_figure():
        fig = _figure()
        fig.axes[0].set_title("middle \u4e2d")
        return fig

    with pytest.warns(UserWarning, match="missing from"):
        save_formats(glyph_figure(), tmp_path / "here", (".png",))
    with FigureSaver(2) as saver:
        _ready(saver)
        saver.save(glyph_figure(), tmp_path / "there", (".png",))
        with pytest.warns(UserWarning, match="missing from"):
            saver.finish()
    assert (tmp_path / "there.png").is_file()


def test_a_worker_ended_mid_figure_leaves_no_temporary_file(tmp_path):
    # a figure that takes a while to save (many points, PDF), ended as a failed report ends it
    fig, ax = plt.subplots(figsize=(4, 3))
    for k in range(40):
        ax.plot(range(4000), [((i * (k + 3)) % 97) / 97 for i in range(4000)])
    saver = FigureSaver(2)
    _ready(saver)
    saver.save(fig, tmp_path / "slow", (".pdf", ".png", ".svg"))
    time.sleep(0.3)  # the worker is saving it now
    saver.close()
    assert not list(tmp_path.glob(".*partial")), list(tmp_path.iterdir())
