"""``lterror plan``: how many runs a study needs, from a pilot."""

from __future__ import annotations

from pathlib import Path

import click


def _fraction(text: str) -> float:
    text = str(text).strip()
    try:
        return float(text[:-1]) / 100.0 if text.endswith("%") else float(text)
    except ValueError:
        from lterror.errors import InputError

        raise InputError(f"{text!r} is not a number or a percentage (e.g. 10% or 0.1)") from None


@click.command()
@click.argument("descriptors", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--ci-width", default="10%", show_default=True,
              help="Wanted width of the 95 % mse interval relative to mse (10% or 0.1).")
@click.option("--ratio", type=float, default=0.8, show_default=True,
              help="The ratio of two algorithms' mse to be found with 80 % and 95 % power.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the simulation.")
def plan(descriptors, ci_width, ratio, seed):
    """Estimate from pilot DESCRIPTORS how many runs give a wanted mse interval width, and how many
    find a given ratio between two algorithms (80 % and 95 % power), by resampling the pilots' runs.

    With two or more descriptors of a scene the power is against the scene's first (the first
    against the second); a lone descriptor is tested against itself scaled by --ratio.
    """
    from lterror.plan import plan as make_plan
    from lterror.report._descriptors import descriptor_paths

    width = _fraction(ci_width)
    for p in make_plan(descriptor_paths(descriptors), width=width, ratio=ratio, seed=seed):
        where = f"{p.scene} / " if p.scene else ""
        n_w = "more than 2**20" if p.n_for_width is None else str(p.n_for_width)
        click.echo(f"{where}{p.name}: pilot N = {p.n_pilot} (cv of the per-run mse {p.cv:.3g}, its interval now "
                   f"{p.width_now:.1%} wide)")
        click.echo(f"  N = {n_w} for a 95 % mse interval {width:.1%} wide")
        against = f"against {p.against}" if p.against else "against itself scaled"
        for pw, n in p.n_for_power.items():
            click.echo(f"  N = {'more than 2**20' if n is None else n} per algorithm to find a ratio of {p.ratio:g} "
                       f"({against}) with {pw:.0%} power")
        for note in p.notes:
            click.echo(f"  note: {note}")
