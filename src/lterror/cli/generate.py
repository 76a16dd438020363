"""``lterror generate`` and ``lterror demo``."""

from __future__ import annotations

from pathlib import Path

import click

from lterror.cli._dask import cluster, dask_options


def _workers(value):
    if value is not None and value < 1:
        raise click.BadParameter("give at least 1 worker", param_hint="--workers")
    return value


@click.command()
@click.argument("study_file", metavar="STUDY.toml", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Study directory (default: ./<study name>). Re-running on it resumes.")
@click.option("--workers", type=int, default=None,
              help="Worker processes (default: fill the cores given the study's threads per run).")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@click.option("--verify", is_flag=True,
              help="Decode every done run in full before resuming (by default its size and header are "
                   "checked); a damaged run is rendered again with its own seed.")
@dask_options
@click.option("--journal", type=click.Choice(["auto", "wal", "delete"]), default="auto", show_default=True,
              help="The manifest's SQLite journal: auto uses the rollback journal (delete) on a network "
                   "file system, where WAL is unsafe.")
def generate(study_file, out, workers, no_progress, verify, dask_spec, dask_scheduler_file, journal):
    """Render a study's N short, independent runs per (scene, algorithm).

    Writes DIR/runs/<scene>/<algorithm>/<idx>_seed<seed>.exr and DIR/manifest.sqlite; resumes an
    interrupted study (only unfinished runs, each with its own seed; a done run whose file is missing
    or damaged is rendered again). A scene with `reference = { algorithm, spp, runs }` also gets its
    reference rendered: the runs in DIR/references/<scene>/, their mean and its noise variance in
    DIR/references/<scene>.{exr,variance.npy,variance-Y.npy,json}. Then `lterror analyze DIR`.
    """
    from lterror.runner import generate as run
    from lterror.study import load_study

    _workers(workers)
    if workers is not None and (dask_spec is not None or dask_scheduler_file is not None):
        raise click.UsageError("--workers is for this machine's worker processes; on Dask the cluster's "
                               "worker threads are the workers (local:K for K of them)")
    study = load_study(study_file)
    out = out if out is not None else Path.cwd() / study.slug
    with cluster(dask_spec, dask_scheduler_file) as client:
        summary = run(study, out=out, workers=workers, progress=not no_progress, verify=verify, client=client,
                      journal=journal)
    click.echo(summary.format())
    if summary.failed:
        raise SystemExit(1)
    click.echo(f"next: lterror analyze {out}")


@click.command()
@click.option("--out", type=click.Path(path_type=Path), default=Path("lterror-demo"), show_default=True,
              help="Where the demo study, its descriptors and report go.")
@click.option("--quick", is_flag=True, help="A tiny version (32x32, 8 runs) that takes seconds.")
@click.option("--workers", type=int, default=None, help="Worker processes (default: fill the cores).")
@click.option("--no-report", is_flag=True, help="Skip the HTML report.")
def demo(out, quick, workers, no_report):
    """Run a built-in study end to end: Mitsuba 3 PT vs LuxCore PSSMLT on a caustic, equal time per run.

    Generates the runs with Mitsuba 3 and LuxCoreRender, analyses both algorithms, writes the
    report and prints the comparison table; about a minute on two cores (seconds with --quick).
    """
    from rich.console import Console

    from lterror.demo import comparison_table, run_demo

    _workers(workers)
    res = run_demo(out=out, quick=quick, workers=workers, report=not no_report)
    console = Console()
    click.echo(res.summary.format())
    console.print(comparison_table(res.descriptors))
    console.print(f"study file:  {res.study_file}")
    console.print(f"runs:        {res.out / 'runs'}  (manifest: {res.out / 'manifest.sqlite'})")
    console.print(f"descriptors: {res.out / 'descriptors'}")
    if res.report is not None:
        console.print(f"report:      {res.report}")
    console.print(f"done in {res.seconds:.0f} s")
