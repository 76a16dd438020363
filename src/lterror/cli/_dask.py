"""The options that put `generate` and `analyze` on a Dask cluster (docs/cluster.md)."""

from __future__ import annotations

import contextlib
from pathlib import Path

import click


def dask_options(command):
    """``--dask local:K|ADDRESS`` and ``--dask-scheduler-file F`` (as ``dask_spec``, ``dask_scheduler_file``)."""
    command = click.option("--dask-scheduler-file", type=click.Path(path_type=Path), default=None,
                           help="Connect to the Dask scheduler that wrote this file "
                                "(dask scheduler --scheduler-file F; dask-jobqueue).")(command)
    return click.option("--dask", "dask_spec", metavar="local:K|ADDRESS", default=None,
                        help="Run on Dask: local:K starts a local cluster of K single-threaded worker "
                             "processes; tcp://HOST:PORT connects to a running scheduler (docs/cluster.md).")(command)


def cluster(spec, scheduler_file):
    """A :class:`distributed.Client` for the options, or None (a context manager either way)."""
    if spec is None and scheduler_file is None:
        return contextlib.nullcontext(None)
    if spec is not None and scheduler_file is not None:
        raise click.UsageError("give --dask or --dask-scheduler-file, not both")
    from lterror.executors.dask import dask_client

    return dask_client(spec, scheduler_file=scheduler_file)
