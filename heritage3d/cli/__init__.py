"""``heritage3d`` console script: a click group; each module in this package adds
its commands through a ``COMMANDS`` list (stage code stays in the stage modules)."""
from __future__ import annotations

import importlib
import logging
import pkgutil
import sys

import click

from .. import __version__, logger
from ..errors import InputError


class _Group(click.Group):
    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except InputError as exc:  # expected errors: one line, no traceback
            click.echo(f"error: {exc}", err=True)
            sys.exit(2)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="heritage3d")
@click.option("-v", "--verbose", count=True, help="More log output (-vv for debug).")
@click.option("-q", "--quiet", is_flag=True, help="Only warnings and errors.")
def main(verbose: int, quiet: bool) -> None:
    """heritage3d: photographs of a statue -> a semantically indexed 3D model."""
    level = logging.WARNING if quiet else logging.DEBUG if verbose > 1 else logging.INFO
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s",
                        datefmt="%H:%M:%S")
    logger.setLevel(level)


for _info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
    for _cmd in importlib.import_module(f"{__name__}.{_info.name}").COMMANDS:
        main.add_command(_cmd)
