"""``lterror analyze`` and ``lterror example``."""

from __future__ import annotations

import contextlib
import importlib
import sys
import threading
from pathlib import Path

import click

from lterror.cli._dask import cluster, dask_options

from lterror.errors import InputError


#: what the command imports after the passes (the statistics thread's, the summary's), ~45 ms
#: that would lengthen the work after the passes; imported on a thread meanwhile (numpy's
#: submodules random and ma load on first use: the bootstrap and np.unique ask for them)
_LATER_MODULES = ("rich.console", "rich.table", "rich._emoji_codes", "lterror.stats", "numpy.random", "numpy.ma")


def _import_summary_modules() -> None:
    for module in _LATER_MODULES:
        importlib.import_module(module)


def _print_summary(descriptors, out_dir) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="lterror: error per second of rendering (METHOD.md section 3)")
    for col in ("label", "N", "mse", "mse 95% interval", "tail index", "E(MSE) combined", "bias² [95%]"):
        table.add_column(col, justify="left" if col == "label" else "right")
    notes = []
    for d in descriptors:
        for sub in [d, *d.channels.values()]:
            label = sub.label if sub.channel == "Y" else f"{sub.label} [{sub.channel}]"
            if sub.scene:
                label = f"{sub.scene}: {label}"
            lo, hi = sub.mse_ci95
            tail = "-" if sub.tail_index is None else f"{sub.tail_index:.2g} ± {sub.tail_index_se:.1g}"
            bias = "-" if sub.bias2 is None else f"{sub.bias2:.3g}"
            if sub.bias2_ci95 is not None:
                bias += f" [{sub.bias2_ci95[0]:.2g}, {sub.bias2_ci95[1]:.2g}]" + (
                    " significant" if sub.bias_significant else " not significant")
            table.add_row(label, str(sub.n), f"{sub.mse:.4g}", f"{lo:.4g} - {hi:.4g}", tail,
                          f"{sub.expected_mse_combined:.4g}", bias)
            if sub.channel == "Y":
                notes += _reliability_notes(sub, label)
    console = Console()
    console.print(table)
    for note in notes:
        console.print(note, markup=False)
    dropped = [r["path"] for d in descriptors for r in d.dropped_runs]
    if dropped:
        console.print(f"dropped {len(dropped)} run(s) with non-finite pixels: {', '.join(dropped[:5])}")
    if out_dir is not None:
        console.print(f"descriptors written to {out_dir}")


def _reliability_notes(d, label: str) -> list[str]:
    """What the summary says beside the numbers where their intervals cannot be trusted as stated."""
    notes = []
    if d.heavy_tail:
        notes.append(f"{label}: heavy tail (tail index {d.tail_index:.2g} ± {d.tail_index_se:.1g} < 2): the "
                     "variance of the per-run MSEs may be infinite, so the intervals are unreliable; the "
                     "90-100 % band of the ESE is the honest summary")
    if d.reference_noise_known is False:
        notes.append(f"{label}: the reference's own noise is unknown (not a reference rendered by lterror): "
                     "mse and bias² include it; a study's [[scene]] reference = { algorithm = ..., spp = ..., "
                     "runs = M }} records it and subtracts it")
    elif d.reference_noise_mse is not None:
        notes.append(f"{label}: the reference's own noise ({d.reference_noise_mse:.3g} per second, "
                     f"{d.reference_noise_mse / d.mse:.1%} of mse) is subtracted in mse_corrected and bias2_corrected")
    if d.n < 20:
        notes.append(f"{label}: only N = {d.n} runs: the intervals are approximate (their measured coverage "
                     "at small N is in docs/statistics.md); render 20 or more runs")
    return notes


@click.command()
@click.argument("runs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--reference", type=click.Path(path_type=Path), default=None,
              help="Reference image; without one the mean of the runs is the reference.")
@click.option("--relative", is_flag=True, help="Relative error E / (Y_ref + 0.001).")
@click.option("--region", type=click.Choice(["center", "full"]), default="center", show_default=True,
              help="'center': the authors' centred power-of-two square; 'full': the whole frame, annular ESE bins.")
@click.option("--channels", type=click.Choice(["Y", "RGB"], case_sensitive=False), default="Y", show_default=True,
              help="'RGB' also writes one descriptor per colour channel (NAME-R, NAME-G, NAME-B).")
@click.option("--spp", type=float, default=None, help="Sample budget of every run (if no manifest or file name says).")
@click.option("--seconds", type=float, default=None, help="Render seconds of every run (if no manifest or file name says).")
@click.option("--name", default=None, help="Algorithm name for the label and the files (default: the runs' folder).")
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Folder for NAME.npz and NAME.json (default for a study: DIR/descriptors).")
@click.option("--drop-nonfinite-runs", is_flag=True, help="Exclude runs with NaN/Inf pixels instead of failing.")
@click.option("--workers", type=click.IntRange(min=1), default=None, help="Threads (default: all cores).")
@click.option("--cache-dir", type=click.Path(path_type=Path), default=None,
              help="Folder for the temporary cache file of reference-less mode (default: memory when the cache "
                   "takes at most a quarter of the available memory, else the system's temp folder).")
@click.option("--tiles", type=click.IntRange(min=0), default=None,
              help="Local ESE: the analysis region in K x K tiles (4 is the usual choice), each tile's spectrum "
                   "kept; off by default (one more FFT per run, about 11 % more CPU). Tiles are at least 8x8 pixels.")
@click.option("--add-to", "add_to", type=click.Path(path_type=Path), default=None,
              help="Fold RUNS into this saved descriptor (NAME.json) without reading its old runs: they follow its "
                   "runs in order. Needs the same reference (by content), region, error kind, channels, size and "
                   "algorithm, and no run or seed it already has; the options not given are the descriptor's.")
@dask_options
@click.option("--dask-decode-twice", is_flag=True,
              help="On Dask without a reference: decode every run again in the second pass instead of "
                   "keeping each chunk's planes on its worker (docs/cluster.md).")
def analyze(runs, reference, relative, region, channels, spp, seconds, name, out, drop_nonfinite_runs,
            workers, cache_dir, tiles, add_to, dask_spec, dask_scheduler_file, dask_decode_twice):
    """Compute the error descriptor of an ensemble of short runs.

    RUNS is a folder of runs, the run files, or a study directory made by `lterror generate`
    (then every scene and algorithm is analysed into DIR/descriptors). Each run's spp and seconds
    come from a study manifest, a manifest.csv beside the runs, the file-name convention
    _sampleBudget_<int>_timeBudget_<seconds>, or --spp/--seconds.
    """
    from lterror.analysis import analyze as run_analysis
    from lterror.analysis import analyze_study
    from lterror.studydir import StudyDir

    # the statistics' and the summary's modules are loaded while the runs are listed and decoded
    threading.Thread(target=_import_summary_modules, name="lterror-imports", daemon=True).start()
    options = dict(reference=reference, relative=relative, region=region, channels=channels.lower(),
                   spp=spp, seconds=seconds, drop_nonfinite_runs=drop_nonfinite_runs, workers=workers,
                   cache_dir=cache_dir)
    progress = sys.stderr.isatty()
    if add_to is not None:
        if dask_spec is not None or dask_scheduler_file is not None:
            raise click.UsageError("--add-to folds runs into a descriptor here; it does not take --dask")
        _add_to(add_to, list(runs), options, tiles=tiles, name=name, out=out, progress=progress)
        return
    options["tiles"] = tiles
    study = len(runs) == 1 and StudyDir(runs[0]).is_study()
    if study and name is not None:
        raise InputError(f"{runs[0]}: --name cannot be used for a whole study (names come from the study file)")
    with cluster(dask_spec, dask_scheduler_file) as client:
        if client is not None:
            options.update(client=client, keep_on_workers=not dask_decode_twice)
        if study:
            with _results_only_on_stdout():
                descriptors = analyze_study(runs[0], out=out, progress=progress, **options)
            _print_summary(descriptors, out or StudyDir(runs[0]).descriptors)
            return
        with _results_only_on_stdout():
            desc = run_analysis(list(runs), name=name, out=out, progress=progress, **options)
    _print_summary([desc], out)


def _results_only_on_stdout():
    """While the runs are analysed, what libraries print to ``sys.stdout`` goes to stderr (OpenEXR's
    bindings print "Warning: Exception raised reading pixel data ..." there for a truncated file),
    so that the command's stdout is its summary alone. The analysis's own threads print nothing
    to stdout meanwhile."""
    return contextlib.redirect_stdout(sys.stderr)


def _add_to(descriptor, runs, options, *, tiles, name, out, progress) -> None:
    """``--add-to``: only the options given on the command line are passed (the others are the
    descriptor's), so that a default is never mistaken for a changed setting."""
    from click.core import ParameterSource

    from lterror.analysis.grow import add_runs

    ctx = click.get_current_context()
    given = {k: v for k, v in {**options, "tiles": tiles}.items()
             if ctx.get_parameter_source(k) not in (ParameterSource.DEFAULT, None)}
    for flag in ("relative", "drop_nonfinite_runs"):
        if flag in given and not given[flag]:
            given.pop(flag)  # a flag left off is not a setting
    with _results_only_on_stdout():
        desc = add_runs(descriptor, runs, name=name, out=out, progress=progress,
                        **{k: given.get(k) for k in ("reference", "relative", "region", "channels", "tiles", "spp",
                                                     "seconds", "drop_nonfinite_runs", "workers", "cache_dir")})
    _print_summary([desc], out or Path(descriptor).parent)


@click.command()
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--runs", "n_runs", type=click.IntRange(min=2), default=64, show_default=True, help="Number of runs N.")
@click.option("--size", default="128x128", show_default=True, help="WIDTHxHEIGHT of each run.")
@click.option("--spp", type=click.IntRange(min=1), default=4, show_default=True, help="Simulated samples per pixel.")
@click.option("--white", type=click.FloatRange(min=0), default=0.5, show_default=True,
              help="White-noise standard deviation at 1 spp (times sqrt of the mean luminance).")
@click.option("--lowfreq", type=click.FloatRange(min=0), default=0.2, show_default=True,
              help="Standard deviation of the low-frequency blotches at 1 spp.")
@click.option("--outliers", type=click.FloatRange(min=0), default=0.5, show_default=True,
              help="Expected number of fireflies per run.")
@click.option("--seed", type=click.IntRange(min=0), default=1, show_default=True, help="Seed of the ensemble.")
def example(out, n_runs, size, spp, white, lowfreq, outliers, seed):
    """Write a SYNTHETIC example ensemble (no renderer involved) with known truth.

    Each run is a known mean image plus white noise, low-frequency blotches and rare fireflies,
    with variance falling as 1/spp like a Monte Carlo renderer's. Writes OUT/runs/*.exr with
    OUT/runs/manifest.csv (spp, simulated seconds, seed), OUT/reference.exr (the true mean) and
    OUT/truth.json. Try: lterror analyze OUT/runs --reference OUT/reference.exr
    """
    from lterror.example import ExampleModel, write_example

    try:
        width, height = (int(v) for v in size.lower().split("x"))
    except ValueError:
        raise InputError(f"--size {size!r}: expected WIDTHxHEIGHT, e.g. 128x128") from None
    if width < 2 or height < 2:
        raise InputError(f"--size {size!r}: each side must be at least 2 pixels")
    model = ExampleModel(width=width, height=height, white=white, lowfreq=lowfreq, outlier_rate=outliers)
    rdir = write_example(out, runs=n_runs, spp=spp, seed=seed, model=model)
    click.echo(f"wrote {n_runs} synthetic runs to {rdir} (reference: {Path(out) / 'reference.exr'}, "
               f"truth: {Path(out) / 'truth.json'})")
