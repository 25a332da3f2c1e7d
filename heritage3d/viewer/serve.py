"""``heritage3d view --serve``: the viewer folder over HTTP, on 127.0.0.1 unless a host is given."""
from __future__ import annotations

import errno
import functools
import http.server
import socket
from pathlib import Path

from .. import logger
from ..core.errors import InputError

LOCAL = "127.0.0.1"


class _Handler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, fmt, *args):  # requests go to the package logger, not stderr
        logger.debug("serve: %s - %s", self.address_string(), fmt % args)


def make_server(folder: Path, port: int = 8000, host: str | None = None) -> http.server.ThreadingHTTPServer:
    """A server for ``folder`` bound to ``host`` (default 127.0.0.1: only this machine can
    connect; any other address must be asked for explicitly). Port 0 picks a free port.
    A port in use or an address that cannot be bound is a one-line InputError."""
    host = LOCAL if host is None else host
    handler = functools.partial(_Handler, directory=str(folder))
    try:
        server = http.server.ThreadingHTTPServer((host, int(port)), handler)
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise InputError(f"{host}:{port}: port in use (choose another with --port)") from None
        raise InputError(f"{host}:{port}: cannot listen there ({exc.strerror or exc})") from None
    except (socket.gaierror, OverflowError) as exc:
        raise InputError(f"--host/--port {host}:{port}: not a usable address ({exc})") from None
    return server


def url(server: http.server.HTTPServer) -> str:
    host, port = server.server_address[:2]
    shown = LOCAL if host in ("0.0.0.0", "") else f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/index.html"
