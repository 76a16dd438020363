"""The ``lterror`` command line: parses options and calls the Python API, nothing more.

Each sub-command lives in its own module of this package and is registered in ``_COMMANDS``.
Errors that the user can fix (:class:`lterror.errors.LterrorError`) are printed as one message
and a non-zero exit status, never as a traceback.
"""

from __future__ import annotations

import importlib
import sys

import click

from lterror.errors import LterrorError

# (module, attribute) of each sub-command
_COMMANDS = [
    ("lterror.cli.analyze", "analyze"),
    ("lterror.cli.analyze", "example"),
    ("lterror.cli.report", "plot"),
    ("lterror.cli.report", "report"),
    ("lterror.cli.generate", "generate"),
    ("lterror.cli.generate", "demo"),
]


class _Group(click.Group):
    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except LterrorError as exc:
            click.echo(f"lterror: error: {exc}", err=True)
            ctx.exit(exc.exit_code)
        except KeyboardInterrupt:
            click.echo("lterror: interrupted", err=True)
            ctx.exit(130)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="lterror")
def main() -> None:
    """Quantify the error of light transport algorithms from many short, independent renderings.

    Implements Celarek, Jakob, Wimmer and Lehtinen, "Quantifying the Error of Light Transport
    Algorithms" (EGSR 2019): expected MSE and its variance, per-pixel standard deviation, and the
    error spectrum ensemble.
    """


for _module, _attr in _COMMANDS:
    main.add_command(getattr(importlib.import_module(_module), _attr))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
