"""Shared figure style: colour-blind-safe palette, matplotlib settings, atomic saving by suffix,
and :class:`FigureSaver`, which saves a report's figures on every core.

The palette is Okabe and Ito's (2008) eight colours, ordered so that the first ones stay
distinguishable for the common colour-vision deficiencies and in greyscale print; yellow, which
is nearly invisible on white, comes last.
"""

from __future__ import annotations

import collections
import contextlib
import os
import pickle
import select
import threading
import warnings
from pathlib import Path
from typing import Iterable, Iterator, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")  # headless: no display is needed (or wanted) to write figures

import matplotlib.pyplot as plt  # noqa: E402

from lterror.errors import InputError  # noqa: E402
from lterror.io.atomic import atomic_path, refuse_foreign_file  # noqa: E402
from lterror.report._worker import READY, Worker  # noqa: E402

OKABE_ITO = (
    "#0072B2",  # blue
    "#D55E00",  # vermillion
    "#009E73",  # bluish green
    "#CC79A7",  # reddish purple
    "#E69F00",  # orange
    "#56B4E9",  # sky blue
    "#000000",  # black
    "#F0E442",  # yellow
)

FIGURE_SUFFIXES = {".svg": "svg", ".pdf": "pdf", ".png": "png"}

# Text stays text in SVG (editable in a paper's figure), fonts are embedded as TrueType in PDF,
# and paths are not simplified so that a plotted curve keeps every data point.
RC = {
    "svg.fonttype": "none",
    "pdf.fonttype": 42,
    "path.simplify": False,
    "font.size": 9,
    "axes.titlesize": 9,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "savefig.dpi": 200,
    "savefig.bbox": "tight",
    "image.interpolation": "nearest",
}


def palette(names: Iterable[str]) -> dict[str, str]:
    """Assign each algorithm name a fixed colour, in order of first appearance.

    Build it once per report from every algorithm of every scene and pass it to each figure, so that
    an algorithm has the same colour throughout. More than eight names cycle through the palette.
    """
    out: dict[str, str] = {}
    for name in names:
        if name not in out:
            out[name] = OKABE_ITO[len(out) % len(OKABE_ITO)]
    return out


def colour_for(name: str, colors: Mapping[str, str] | None, index: int) -> str:
    """``colors[name]`` if given, else the palette colour of position ``index``."""
    if colors and name in colors:
        return colors[name]
    return OKABE_ITO[index % len(OKABE_ITO)]


@contextlib.contextmanager
def style() -> Iterator[None]:
    """Context in which figures are drawn and saved with :data:`RC`."""
    with plt.rc_context(RC):
        yield


def figure_format(out: str | os.PathLike) -> str:
    """matplotlib format name for the suffix of ``out``; InputError for anything but .svg/.pdf/.png."""
    suffix = Path(out).suffix.lower()
    if suffix not in FIGURE_SUFFIXES:
        raise InputError(f"{out}: unsupported figure format {suffix or '(no suffix)'}; "
                         "name the output .svg, .pdf or .png")
    return FIGURE_SUFFIXES[suffix]


#: what every figure lterror writes carries in its metadata (PNG Software, SVG and PDF Creator)
FIGURE_MARK = "lterror figure"


def _is_our_figure(path: Path) -> bool:
    try:
        return FIGURE_MARK.encode() in path.read_bytes()
    except OSError:
        return False


def save_figure(fig, out: str | os.PathLike, *, close: bool = True, owned: bool = False) -> Path:
    """Write ``fig`` to ``out`` (format from the suffix) atomically, close it, return the path.

    A file already at ``out`` is replaced only if it is a figure lterror wrote (its metadata holds
    :data:`FIGURE_MARK`), or with ``owned`` (a report, whose folder's record says what it wrote)."""
    fmt = figure_format(out)
    target = Path(out)
    try:
        if not owned:
            refuse_foreign_file(target, ours=target.is_file() and _is_our_figure(target), what="a figure")
        with style(), atomic_path(target) as tmp:
            # metadata without a date keeps SVG/PDF output reproducible byte for byte
            meta = {"svg": {"Date": None, "Creator": FIGURE_MARK}, "pdf": {"CreationDate": None, "Creator": FIGURE_MARK},
                    "png": {"Software": FIGURE_MARK}}.get(fmt, {})
            fig.savefig(tmp, format=fmt, metadata=meta)
    finally:
        if close:
            plt.close(fig)
    return target


def save_formats(fig, base: str | os.PathLike, suffixes: Iterable[str]) -> list[Path]:
    """Write ``fig`` as ``base`` + each suffix (e.g. ``(".svg", ".pdf", ".png")``), then close it.

    The layout is computed by the first save and kept for the others (each would otherwise run
    the constrained layout again: a third of a report's time)."""
    try:
        paths = []
        for s in suffixes:
            paths.append(save_figure(fig, f"{base}{s}", close=False, owned=True))
            fig.set_layout_engine("none")
        return paths
    finally:
        plt.close(fig)


def plain(text: str) -> str:
    """``text`` shown literally by matplotlib (a ``$`` would otherwise start mathtext)."""
    return str(text).replace("$", r"\$")


#: pickled figures waiting for a worker, at most (beyond, :meth:`FigureSaver.save` saves here)
WAITING_BYTES = 256 << 20


class FigureSaver:
    """Saves figures (:func:`save_formats`) in this process and in ``workers - 1`` worker processes
    at once: drawing and encoding a figure (constrained layout, Agg, the PDF's embedded fonts) is
    most of a report's time, and in one process it runs on one core.

    The workers (:mod:`lterror.report._worker`) are fresh interpreters, started at once, which
    import the figure modules while this process loads the descriptors. They never run the
    caller's script (``multiprocessing``'s spawn and forkserver do, which breaks a script without
    an ``if __name__ == "__main__"`` guard) and are never forked from it (a fork copies a
    notebook's threads mid-work).

    :meth:`save` pickles the figure for the workers (up to :data:`WAITING_BYTES` of them waiting,
    beyond that it saves here): this process goes on making the next figures while the workers
    save. A thread here gives each waiting figure to the next worker that is free; :meth:`finish`
    saves here the figures no worker has taken yet, newest first (the figures themselves: a
    figure unpickled where it was made came out, once in about ten reports, with a different
    tight bounding box in its PDF), and what a worker that died was given, and waits for the
    rest. It raises the first error a worker had (an :class:`OSError`, say) as saving here would,
    and gives the workers' warnings. A figure that cannot be pickled, and every figure where no
    worker started or with ``workers=1``, is saved here."""

    def __init__(self, workers: int | None = None):
        self.workers = max(1, int(workers if workers is not None else os.cpu_count() or 1))
        self._lock = threading.Condition()
        # (job, figure) no worker has taken; the figure itself (closed in pyplot) stays until its
        # job is done, so that a job taken back here saves the very figure made here, not a copy
        self._waiting: collections.deque = collections.deque()
        self._state: dict = {}  # worker -> None (starting), "idle", or the (job, figure) it is saving
        self._errors: list[BaseException] = []
        self._warnings: list[tuple[type, str]] = []  # the workers', given here by finish()
        for worker in (Worker.start() for _ in range(self.workers - 1)):
            if worker is not None:
                self._state[worker] = None
        self._thread = None
        if self._state:
            self._thread = threading.Thread(target=self._dispatch, name="lterror-figures", daemon=True)
            self._thread.start()

    def _give(self) -> None:
        """Hand waiting jobs to idle workers (with the lock held)."""
        for worker, state in list(self._state.items()):
            if state == "idle" and self._waiting:
                entry = self._waiting.popleft()
                if worker.send(entry[0]):
                    self._state[worker] = entry
                else:
                    self._waiting.appendleft(entry)
                    self._lost(worker)

    def _lost(self, worker) -> None:
        """``worker`` ended: its job goes back to the waiting ones (with the lock held)."""
        entry = self._state.pop(worker, None)
        if isinstance(entry, tuple):
            self._waiting.appendleft(entry)
        self._lock.notify_all()

    def _dispatch(self) -> None:
        """The thread that reads the workers' answers and gives them the waiting jobs. Should it
        fail, every worker counts as ended: this process saves their figures."""
        try:
            while True:
                with self._lock:
                    workers = list(self._state)
                if not workers:
                    return
                readable, _, _ = select.select(workers, [], [])
                for worker in readable:
                    messages = worker.messages()
                    with self._lock:
                        if messages is None:
                            self._lost(worker)
                            continue
                        for message in messages:  # READY, or a job's (error or None, warnings)
                            if not (isinstance(message, str) and message == READY):
                                error, found = message
                                if error is not None:
                                    self._errors.append(error)
                                self._warnings.extend(found)
                            self._state[worker] = "idle"
                        self._give()
                        self._lock.notify_all()
        except BaseException:  # noqa: BLE001 - nothing is lost: the figures are saved here instead
            with self._lock:
                for worker in list(self._state):
                    self._lost(worker)

    def save(self, fig, base: str | os.PathLike, suffixes: Sequence[str]) -> list[Path]:
        """Write ``fig`` as ``base`` + each suffix (here, or by the time :meth:`finish` returns),
        close it, and return the paths it is written to."""
        suffixes = tuple(suffixes)
        paths = [Path(f"{base}{s}") for s in suffixes]
        with self._lock:
            room = bool(self._state) and sum(len(job[0]) for job, _ in self._waiting) < WAITING_BYTES
        if room:
            try:
                blob = pickle.dumps(fig, protocol=pickle.HIGHEST_PROTOCOL)
            except (pickle.PicklingError, TypeError, AttributeError):
                blob = None
            if blob is not None:
                plt.close(fig)
                with self._lock:  # a worker's directory need not be this process's: absolute paths
                    self._waiting.append(((blob, os.path.abspath(base), suffixes), fig))
                    self._give()
                return paths
        save_formats(fig, base, suffixes)
        return paths

    def finish(self) -> None:
        """Save here the figures no worker has taken, wait for the workers' ones; raise the first
        error a worker had."""
        while True:
            with self._lock:
                if self._waiting:
                    job, fig = self._waiting.pop()
                elif any(isinstance(s, tuple) for s in self._state.values()):
                    self._lock.wait(timeout=1.0)
                    continue
                else:
                    errors, self._errors = self._errors, []
                    found, self._warnings = self._warnings, []
                    break
            save_formats(fig, job[1], job[2])
        for category, message in found:
            warnings.warn(message, category, stacklevel=2)
        if errors:
            raise errors[0]

    def close(self) -> None:
        """End the workers. One still starting, or still saving a figure (after an error here),
        is terminated: it removes the figure's temporary file and exits."""
        with self._lock:
            self._waiting.clear()
            workers = list(self._state)
            busy = {w for w, s in self._state.items() if s != "idle"}
        for worker in workers:
            if worker in busy:
                worker.proc.terminate()
            else:
                worker.close_input()
        if self._thread is not None:  # it ends when every worker's output has
            self._thread.join(timeout=10)
            self._thread = None
        for worker in workers:
            worker.stop(wait=1.0)

    def __enter__(self) -> "FigureSaver":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

