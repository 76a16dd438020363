"""``lterror reproduce``."""

from __future__ import annotations

from pathlib import Path

import click

from lterror.cli._dask import cluster, dask_options


@click.command()
@click.option("--quick", "mode", flag_value="quick", help="Tiny sizes, only the robust findings (a few minutes).")
@click.option("--full", "mode", flag_value="full", help="The paper's sizes (512x512, N = 4000): a cluster's work.")
@click.option("--only", "only", multiple=True, metavar="NAME",
              help="Run only this experiment (repeatable): pt_vs_pssmlt, large_steps, smaller_n, chains, "
                   "biased_consistent, mse_vs_n, samplers, paper_scenes.")
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Output folder (default: ./lterror-reproduce-<mode>). Re-running on it resumes.")
@click.option("--workers", type=int, default=None, help="Worker processes per study (default: fill the cores).")
@click.option("--no-progress", is_flag=True, help="No progress bars.")
@dask_options
def reproduce(mode, only, out, workers, no_progress, dask_spec, dask_scheduler_file):
    """Run the experiments of Celarek et al. (EGSR 2019) and check the paper's findings.

    Writes one study directory (with its report) per study, OUT/index.html with the table of
    findings (measured value, interval, threshold, verdict) linking them, and OUT/findings.json;
    prints the table. The default size takes about 90 minutes on 2 cores; with --dask the studies
    are rendered on a Dask cluster (docs/cluster.md). Exit status 1 when a finding failed.
    """
    from rich.console import Console

    from lterror.reproduce import findings_table
    from lterror.reproduce import reproduce as run

    if workers is not None and workers < 1:
        raise click.BadParameter("give at least 1 worker", param_hint="--workers")
    if workers is not None and (dask_spec is not None or dask_scheduler_file is not None):
        raise click.UsageError("--workers is for this machine's worker processes; on Dask the cluster's "
                               "worker threads are the workers (local:K for K of them)")
    with cluster(dask_spec, dask_scheduler_file) as client:
        outcome = run(mode=mode or "default", only=list(only) or None, out=out, workers=workers,
                      progress=not no_progress, client=client)
    Console(width=160).print(findings_table(outcome.findings))
    click.echo(f"summary: {outcome.index}\nfindings: {outcome.json}")
    if outcome.failed:
        click.echo(f"lterror: {len(outcome.failed)} finding{'s' if len(outcome.failed) > 1 else ''} failed", err=True)
        raise SystemExit(1)
