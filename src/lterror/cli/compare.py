"""``lterror compare``: the equal-time table with the time to a target RMSE."""

from __future__ import annotations

from pathlib import Path

import click


@click.command()
@click.argument("descriptors", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--target-rmse", type=float, default=None,
              help="RMSE to reach, in the images' units (default, per scene: the best algorithm's RMSE at its "
                   "budget).")
def compare(descriptors, target_rmse):
    """Compare algorithms at equal time, and say how long each needs to reach a target RMSE.

    DESCRIPTORS: one per algorithm and scene (files, or folders such as a study's descriptors/); the
    rungs of a budget ladder give that algorithm's time to target from its fitted rate instead of
    the per-second rule. The table is the one `lterror demo` prints, with the simultaneous intervals
    and verdicts of the equal-time comparison, plus T* (seconds to the target), its 95 % interval
    and the equal-quality time ratio to the fastest.
    """
    from rich.console import Console

    from lterror.demo import comparison_table
    from lterror.descriptor import load
    from lterror.report._descriptors import descriptor_paths
    from lterror.target import time_to_target

    ds = [load(p) for p in descriptor_paths(descriptors)]
    targets = time_to_target(ds, target_rmse=target_rmse)
    rows = [d for d in ds if d.rung is None or d.rung.get("multiple", 1) == 1]
    Console(width=160).print(comparison_table(rows, targets=targets))
    for scene in dict.fromkeys(t.scene for t in targets):
        t = next(t for t in targets if t.scene == scene)
        click.echo(f"{scene + ': ' if scene else ''}target RMSE {t.target_rmse:.4g}"
                   + (" (the best algorithm's at its budget)" if target_rmse is None else ""))
