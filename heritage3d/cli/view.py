"""Command ``view``: the browser viewer of an indexed model (and the report page)."""
from __future__ import annotations

from pathlib import Path

import click

from ..core.lock import workspace_lock
from ..viewer import ViewerConfig
from .options import configured, workspace_option


@click.command("view", short_help="Write (and optionally serve) a browser viewer of the indexed model.")
@workspace_option("Workspace with the indexed model (from fuse). [required]", lock=False)
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Viewer folder (default WS/viewer).")
@click.option("--overwrite", is_flag=True, help="Replace an existing viewer folder.")
@click.option("--serve", is_flag=True, help="Serve the viewer over HTTP after writing it (Ctrl-C stops).")
@click.option("--port", type=int, default=None, help="--serve: port (default 8000; 0 = any free one).")
@click.option("--host", default=None,
              help="--serve: address to bind (default 127.0.0.1, this machine only; e.g. 0.0.0.0 for all).")
@configured(ViewerConfig)
def view(workspace, out, overwrite, serve, port, host, conf):
    """Write a self-contained viewer of WORKSPACE's model (WS/viewer/index.html: opens from
    file://, no network) and the report page WS/report/index.html."""
    from ..core.errors import InputError
    from ..viewer import main
    from ..viewer.serve import make_server, url

    if not serve and (port is not None or host is not None):
        raise InputError("--port/--host: only with --serve")
    port = 8000 if port is None else port
    server = make_server(out or workspace / "viewer", port, host) if serve else None  # port errors before writing
    try:
        with workspace_lock(workspace, "view"):  # while writing only: --serve then reads
            index = main(conf, workspace, out=out, overwrite=overwrite)
        click.echo(f"wrote {index}")
        click.echo(f"report {Path(workspace) / 'report' / 'index.html'}")
        if server is None:
            return
        click.echo(f"serving {index.parent} at {url(server)} (Ctrl-C stops)", nl=True)
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        if server is not None:
            server.server_close()


COMMANDS = [view]
