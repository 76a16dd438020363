"""``lterror convergence``: the rate of a budget ladder's error per frequency band."""

from __future__ import annotations

from pathlib import Path

import click


@click.command()
@click.argument("descriptors", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Write the rates as JSON (RATES.json): per algorithm and band alpha and alpha_ci95.")
@click.option("--time", "time_", type=click.Choice(["seconds", "spp"]), default="seconds", show_default=True,
              help="T of the fit: the rungs' measured mean seconds per run, or their mean budget.")
@click.option("--resamples", type=click.IntRange(min=100), default=2000, show_default=True,
              help="Bootstrap resamples (runs within each rung).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the bootstrap.")
def convergence(descriptors, out, time_, resamples, seed):
    """Fit P ~ T^-alpha of the error power per frequency band over the rungs of budget ladders.

    DESCRIPTORS are the rungs' descriptors (files, or folders such as a study's descriptors/), as
    `lterror analyze` writes them for a study with budgets = [1, 2, 4, 8]. Per ladder: alpha of the
    low, mid and high thirds of the frequencies and of the total MSE with 95 % bootstrap intervals,
    and with a reference the variance and squared-bias parts. alpha = 1 is unbiased Monte Carlo.
    """
    from lterror.convergence import convergence as fit
    from lterror.report._descriptors import descriptor_paths

    result = fit(descriptor_paths(descriptors), time=time_, resamples=resamples, seed=seed)
    for f in result.fits:
        rungs = ", ".join(f"{r['multiple']}x: {r['n']} runs, {r['spp']:.4g} spp, {r['seconds']:.3g} s" for r in f.rungs)
        click.echo(f"{f.scene + ' / ' if f.scene else ''}{f.algorithm} ({rungs}; T = {f.time})")
        for line in f.verdicts():
            click.echo(f"  {line}")
        for note in f.notes:
            click.echo(f"  note: {note}")
    if out is not None:
        click.echo(f"wrote {result.save(out)}")
