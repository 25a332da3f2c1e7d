"""``view --serve``: HTTP on 127.0.0.1 only unless --host is given; port in use is one line."""
from __future__ import annotations

import socket
import subprocess
import sys
import threading
import urllib.request
from pathlib import Path

import pytest

from heritage3d.core.errors import InputError
from heritage3d.viewer.serve import make_server, url

CLI = str(Path(sys.executable).parent / "heritage3d")  # the console script of this environment


def _get(u: str) -> bytes:
    with urllib.request.urlopen(u, timeout=10) as r:
        assert r.status == 200
        return r.read()


def _refused(host: str, port: int) -> bool:
    try:
        socket.create_connection((host, port), timeout=3).close()
        return False
    except ConnectionRefusedError:
        return True


def _other_addresses() -> list[str]:
    """Addresses of this machine other than 127.0.0.1: another loopback one, and the
    outward interface's address when there is one."""
    out = ["127.0.0.2"]
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))   # no packet is sent: this only picks the outward interface
            ip = s.getsockname()[0]
        if not ip.startswith("127.") and ip != "0.0.0.0":
            out.append(ip)
    except OSError:
        pass
    return out


@pytest.fixture
def served(tmp_path):
    def start(host=None):
        (tmp_path / "index.html").write_text("<title>ok</title>")
        server = make_server(tmp_path, 0, host)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        servers.append(server)
        return server
    servers = []
    yield start
    for s in servers:
        s.shutdown()
        s.server_close()


def test_serves_on_loopback_only_by_default(served):
    server = served()
    host, port = server.server_address[:2]
    assert host == "127.0.0.1" and url(server) == f"http://127.0.0.1:{port}/index.html"
    assert _get(url(server)) == b"<title>ok</title>"
    for other in _other_addresses():
        assert _refused(other, port), f"{other}:{port} answered although only 127.0.0.1 was asked for"


def test_other_addresses_only_with_explicit_host(served):
    server = served("0.0.0.0")
    port = server.server_address[1]
    for other in _other_addresses():
        assert _get(f"http://{other}:{port}/index.html") == b"<title>ok</title>"


def test_port_in_use_is_an_input_error(served):
    port = served().server_address[1]
    with pytest.raises(InputError, match=f"127.0.0.1:{port}: port in use"):
        make_server(".", port)


def test_cli_serve_prints_url_and_answers(viewer_index, model_ws, tmp_path):
    """The real command in a subprocess: writes the viewer, prints the URL, serves it."""
    out = tmp_path / "v"
    proc = subprocess.Popen([CLI, "view", "-w", str(model_ws), "--out", str(out),
                             "--points", "2000", "--serve", "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("serving "):
                break
        served_url = lines[-1].split(" at ")[1].split()[0]
        assert served_url.startswith("http://127.0.0.1:")
        assert b"data.js" in _get(served_url) and b"viewer.js" in _get(served_url)
        assert _get(served_url.replace("index.html", "three/LICENSE")).startswith(b"The MIT License")
        port = int(served_url.split(":")[2].split("/")[0])
        # a second server on that port: one line, exit 2, nothing written
        r = subprocess.run([CLI, "view", "-w", str(model_ws), "--out",
                            str(tmp_path / "w"), "--serve", "--port", str(port)], capture_output=True, text=True)
        assert r.returncode == 2 and r.stderr.strip() == f"error: 127.0.0.1:{port}: port in use " \
                                                        "(choose another with --port)"
        assert not (tmp_path / "w").exists()
    finally:
        proc.terminate()
        proc.wait(10)
