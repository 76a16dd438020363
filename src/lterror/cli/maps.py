"""``lterror plot winner``, ``plot bias``, ``plot spectrum-2d`` and ``plot local-ese``: where in the
image (issue 15). Registered under ``lterror plot`` (``cli/__init__.py::_PLOT_COMMANDS``)."""

from __future__ import annotations

from pathlib import Path

import click

_OUT = click.option("--out", type=click.Path(path_type=Path), required=True,
                    help="Output file; the format follows the suffix: .svg, .pdf or .png.")
_FDR = click.option("--fdr", type=click.FloatRange(min=0, max=1, min_open=True, max_open=True), default=0.05,
                    show_default=True, help="False discovery rate controlled over the region's pixels.")


def _load(paths):
    from lterror.report._descriptors import load_for_figures

    return [load_for_figures(p) for p in paths]


@click.command("winner")
@click.argument("a", type=click.Path(path_type=Path))
@click.argument("b", type=click.Path(path_type=Path))
@_OUT
@_FDR
def winner(a, b, out, fdr):
    """Where algorithm A's error is lower than B's: a per-pixel test of the two descriptors' error
    variances (per second), the false discovery rate controlled over the pixels; drawn in three
    colours (A better, B better, no evidence) over the mean image, with the share each wins."""
    from lterror.maps import winner_map
    from lterror.report._style import save_figure
    from lterror.report.maps import winner_figure

    da, db = _load([a, b])
    r = winner_map(da, db, fdr=fdr)
    path = save_figure(winner_figure(da, db, result=r), out)
    click.echo(f"wrote {path} ({da.name} better in {r.share_a:.1%} of the pixels, {db.name} in {r.share_b:.1%}; "
               f"false discovery rate {fdr:g})")
    if r.means_disagree:
        click.echo(f"note: the mean images differ in {r.mean_disagreement:.0%} of the pixels: without a reference "
                   "a lower variance is not a lower error")


@click.command("bias")
@click.argument("descriptors", nargs=-1, required=True, type=click.Path(path_type=Path))
@_OUT
@_FDR
def bias(descriptors, out, fdr):
    """Where the mean of each descriptor's runs differs from its reference (FDR-controlled)."""
    from lterror.report._style import save_figure
    from lterror.report.maps import bias_figure

    click.echo(f"wrote {save_figure(bias_figure(_load(descriptors), fdr=fdr), out)}")


@click.command("spectrum-2d")
@click.argument("descriptors", nargs=-1, required=True, type=click.Path(path_type=Path))
@_OUT
def spectrum_2d(descriptors, out):
    """The mean 2D power spectrum of the time-normalised error, log scale, DC in the centre."""
    from lterror.report._style import save_figure
    from lterror.report.maps import spectrum_2d_figure

    click.echo(f"wrote {save_figure(spectrum_2d_figure(_load(descriptors)), out)}")


@click.command("local-ese")
@click.argument("descriptors", nargs=-1, required=True, type=click.Path(path_type=Path))
@_OUT
def local_ese(descriptors, out):
    """The local ESE: per tile, the ratio of low- to high-frequency error power (1: white)."""
    from lterror.report._style import save_figure
    from lterror.report.maps import local_ese_figure

    click.echo(f"wrote {save_figure(local_ese_figure(_load(descriptors)), out)}")
