"""``lterror plot ese``, ``lterror plot mse-vs-n`` and ``lterror report``."""

from __future__ import annotations

from pathlib import Path

import click

from lterror.errors import InputError


@click.group()
def plot() -> None:
    """Write a figure (SVG or PDF for papers, PNG) from descriptors or a test integrand."""


@plot.command("ese")
@click.argument("descriptors", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), required=True,
              help="Output file; the format follows the suffix: .svg, .pdf or .png.")
@click.option("--title", default=None, help="Figure title.")
@click.option("--ci", is_flag=True,
              help="Draw the 95 % interval of each ensemble-mean curve (the descriptor's ese_mean_ci95) as a "
                   "thin band around its line.")
def plot_ese_cmd(descriptors, out, title, ci):
    """Plot the error spectrum ensemble of one or more DESCRIPTORS (NAME.json or NAME.npz) on shared axes.

    Per algorithm: the ensemble mean as a line and the tail, body and head percentile bands in its
    colour; the legend shows each descriptor's label. Descriptors of different region sizes, error
    kinds (absolute, relative), reference modes (a reference image, the mean of the runs) or channels
    cannot share a plot.
    """
    from lterror.descriptor import check_comparable
    from lterror.report._descriptors import load_for_figures
    from lterror.report.plots import check_ci, check_same_region, plot_ese

    loaded = [load_for_figures(p) for p in descriptors]
    check_same_region(loaded)
    for path, d in zip(descriptors[1:], loaded[1:]):
        try:
            check_comparable([loaded[0], d])
        except InputError as exc:
            raise InputError(f"{descriptors[0]} and {path}: {exc}") from None
    if ci:
        for path, d in zip(descriptors, loaded):
            try:
                check_ci([d])
            except InputError as exc:
                raise InputError(f"{path}: {exc}") from None
    path = plot_ese(loaded, out=out, title=title, ci=ci)
    click.echo(f"wrote {path}")


@plot.command("mse-vs-n")
@click.argument("descriptor", required=False, type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), required=True,
              help="Output file; the format follows the suffix: .svg, .pdf or .png.")
@click.option("--reference", type=click.Path(path_type=Path), default=None,
              help="The truth to measure against (default: the descriptor's reference).")
@click.option("--proxy-only", is_flag=True,
              help="Without a reference: plot the proxy estimate and its 1/k line alone (it needs no truth).")
@click.option("--integrand", is_flag=True,
              help="Use the test integrand f(u) = 1/(u + 0.0001), u uniform on [0, 1) (integral ln 10001, "
                   "known variance) instead of a descriptor's runs.")
@click.option("--runs", "n_runs", type=click.IntRange(min=2), default=1000, show_default=True,
              help="With --integrand: number of runs N.")
@click.option("--samples", type=click.IntRange(min=1), default=1000, show_default=True,
              help="With --integrand: samples per run.")
@click.option("--seed", type=int, default=1, show_default=True, help="With --integrand: seed.")
def plot_mse_vs_n_cmd(descriptor, out, reference, proxy_only, integrand, n_runs, samples, seed):
    """Plot the MSE of the mean of the first k runs and the proxy estimate of E(MSE), k = 2..N.

    Give a DESCRIPTOR whose runs are still on disk and which has a reference (or --reference), e.g.
    the example ensemble with its known truth, or --proxy-only for the proxy curve of a study
    without one; or --integrand for the test integrand of the paper, with its closed-form
    variance. Log-log axes, with the 1/k line through the N-run estimate.
    """
    from lterror.report.mse_vs_n import descriptor_curves, integrand_curves, plot_mse_vs_n

    if integrand:
        if descriptor is not None or reference is not None or proxy_only:
            raise InputError("--integrand takes no DESCRIPTOR, --reference or --proxy-only: it plots the "
                             "test integrand")
        curves = integrand_curves(runs=n_runs, samples=samples, seed=seed)
    else:
        if descriptor is None:
            raise InputError("give a DESCRIPTOR (NAME.json) whose runs are on disk, or --integrand")
        from lterror.report._descriptors import load_for_figures

        curves = descriptor_curves(load_for_figures(descriptor), reference=reference, proxy_only=proxy_only)
    path = plot_mse_vs_n(curves, out=out)
    click.echo(f"wrote {path} (N = {curves.n}; proxy E(MSE) at N: {curves.proxy[-1]:.4g})")


@click.command()
@click.argument("source", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Report folder (default: SOURCE/report); gets index.html and figures/. A folder "
                   "holding files lterror did not write is refused (see --force).")
@click.option("--title", default=None, help="Page title.")
@click.option("--force", is_flag=True,
              help="Write the report into an --out folder that holds files lterror did not write: files "
                   "at the report's own names (index.html, figures/...) are overwritten; nothing else is "
                   "touched and nothing lterror did not write is deleted.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Processes that draw and save the figures at once (default: all cores).")
def report(source, out, title, force, workers):
    """Write one self-contained HTML report for a study directory or a folder of descriptors.

    Per scene: the equal-time comparison table with intervals and verdicts, the ESE plot, SDpp side by
    side, covariance, the mean image and the best/median/worst runs; then the study's settings. The
    page has every figure inline and needs no network: open OUT/index.html in a browser. A later
    report into the same folder removes only the files an earlier report wrote there and that it no
    longer writes (they are listed in OUT/.lterror-report.json).
    """
    from lterror.report.html import report as write_report

    path = write_report(source, out=out, title=title, force=force, workers=workers)
    click.echo(f"report written to {path}")
