"""``heritage3d`` console script: a click group; each module in this package adds
its commands through a ``COMMANDS`` list (stage code stays in the stage modules)."""
from __future__ import annotations

import errno
import importlib
import pkgutil
import sys

import click

from .. import __version__, configure_logging
from ..core.errors import InputError


_USER_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM}


class _Group(click.Group):
    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except InputError as exc:  # expected errors: one line, no traceback
            click.echo(f"error: {exc}", err=True)
            sys.exit(2)
        except OSError as exc:  # a full disk, a read-only or forbidden folder: the user's to fix
            if exc.errno not in _USER_ERRNOS:
                raise
            click.echo(f"error: {exc.filename or 'output'}: {exc.strerror} (free space or fix the folder's "
                       "permissions, then rerun)", err=True)
            sys.exit(2)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="heritage3d")
@click.option("-v", "--verbose", count=True, help="heritage3d's progress log (INFO); -vv: its debug log too.")
@click.option("-q", "--quiet", is_flag=True, help="Only errors: no warnings, no progress bars.")
@click.pass_context
def main(ctx, verbose: int, quiet: bool) -> None:
    """heritage3d: photographs of a statue -> a semantically indexed 3D model.

    Every command takes -w/--workspace for its workspace and --config FILE.yaml for its
    options (docs/config.md)."""
    configure_logging(verbose, quiet)
    if quiet:
        ctx.call_on_close(_hide_progress_bars())


def _hide_progress_bars():
    """Turn every tqdm bar off until the returned function restores them (tqdm reads its
    TQDM_DISABLE variable at import, too late for a command-line flag)."""
    from tqdm import std

    raw = std.tqdm.__dict__["__init__"]

    def quiet_init(self, *args, **kwargs):
        kwargs["disable"] = True
        raw.__get__(self, type(self))(*args, **kwargs)

    std.tqdm.__init__ = quiet_init

    def restore():
        std.tqdm.__init__ = raw
    return restore


for _info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
    for _cmd in importlib.import_module(f"{__name__}.{_info.name}").COMMANDS:
        main.add_command(_cmd)
