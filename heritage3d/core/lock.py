"""One workspace, one writer: ``WS/.heritage3d.lock``.

A writing command holds an exclusive ``flock`` on ``WS/.heritage3d.lock`` while it runs;
the file names the holder (pid, host, command, start time, as JSON) so that a second
command is refused with one line naming it. The kernel drops a ``flock`` when its process
dies, so the lock file a killed command leaves behind is taken over when its pid is gone
from this host (logged). A file written on another host (a shared disk) cannot be checked
that way and is refused, naming the file to remove. Re-entrant within one thread (``run``
holds it while its stages run).
"""
from __future__ import annotations

import contextlib
import errno
import fcntl
import functools
import inspect
import json
import os
import shutil
import socket
import threading
import time
from pathlib import Path

from .. import logger
from .errors import InputError
from .io import pid_alive

LOCK_NAME = ".heritage3d.lock"
_held: dict[tuple[str, int], int] = {}  # (workspace, thread) -> nesting depth
_held_guard = threading.Lock()


class WorkspaceBusy(InputError):
    """Another command is writing into the workspace."""


def holder(root: Path) -> dict | None:
    """What ``WS/.heritage3d.lock`` says about its writer (pid, host, command, started), or
    None when there is no (readable) lock file."""
    try:
        data = json.loads((Path(root) / LOCK_NAME).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _describe(h: dict | None) -> str:
    if not h:
        return "another heritage3d command"
    since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(h.get("started", 0)))
    return f"`heritage3d {h.get('command', '?')}` (pid {h.get('pid', '?')} on {h.get('host', '?')}, since {since})"


def _unwritable(root: Path, exc: OSError) -> InputError:
    return InputError(f"{root}: workspace is not writable ({exc.strerror or exc})")


def _open_locked(root: Path, path: Path) -> int:
    """An fd of ``path`` holding its exclusive flock (retried when the file was replaced
    between open and flock); WorkspaceBusy when a live process holds it."""
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise _unwritable(root, exc) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise WorkspaceBusy(f"{root}: in use by {_describe(holder(root))}; "
                                    "wait for it to finish (one writer per workspace)") from None
            raise _unwritable(root, exc) from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:  # released and removed meanwhile
            same = False
        if same:
            return fd
        os.close(fd)


def _claim(root: Path, fd: int, command: str) -> None:
    """Write this process into the lock file; a file left by another host is refused."""
    old = holder(root)
    host = socket.gethostname()
    if old and old.get("host") not in (None, host):
        raise WorkspaceBusy(f"{root}: lock file {root / LOCK_NAME} was written by {_describe(old)}, another "
                            "host; remove it if that command is no longer running")
    if old and old.get("pid") not in (None, os.getpid()) and not pid_alive(int(old["pid"])):
        logger.warning("%s: taking over the lock of %s, which is gone", root, _describe(old))
    data = json.dumps({"pid": os.getpid(), "host": host, "command": command, "started": time.time()})
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, data.encode(), 0)
    except OSError as exc:
        raise _unwritable(root, exc) from None


def _remove_if_empty(root: Path, created: bool) -> None:
    """Remove a workspace this lock created when no file was written into it."""
    if created and root.is_dir() and all(p.is_dir() for p in root.rglob("*")):
        shutil.rmtree(root, ignore_errors=True)


@contextlib.contextmanager
def workspace_lock(root: Path, command: str):
    """Hold the workspace ``root``'s writer lock for the block (``command`` names the
    holder in the refusal of others). A missing ``root`` is created, and removed again
    on the way out when nothing but empty folders was written into it."""
    root = Path(root).absolute()
    key = (str(root), threading.get_ident())
    with _held_guard:
        nested = key in _held
        if nested:
            _held[key] += 1
    if nested:
        try:
            yield root
        finally:
            with _held_guard:
                _held[key] -= 1
        return
    created = not root.exists()
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _unwritable(root, exc) from None
    path = root / LOCK_NAME
    fd = None
    try:
        fd = _open_locked(root, path)
        _claim(root, fd, command)
    except BaseException:
        if fd is not None:
            os.close(fd)
        _remove_if_empty(root, created)
        raise
    with _held_guard:
        _held[key] = 1
    try:
        yield root
    finally:
        with _held_guard:
            _held.pop(key, None)
        with contextlib.suppress(OSError):
            path.unlink()  # before the flock goes: a waiting opener then retries on a fresh file
        os.close(fd)
        _remove_if_empty(root, created)


def locked(command: str):
    """Decorator: the function runs holding the writer lock of its ``workspace`` argument."""
    def decorate(fn):
        signature = inspect.signature(fn)

        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            with workspace_lock(signature.bind(*args, **kwargs).arguments["workspace"], command):
                return fn(*args, **kwargs)
        return wrapper
    return decorate


def die_with_parent() -> None:
    """Worker-process initializer: the worker is killed when the process that started it
    dies (Linux ``PR_SET_PDEATHSIG``; elsewhere nothing). A SIGKILLed command must not
    leave workers writing into a workspace whose lock is already gone."""
    import ctypes
    import signal
    import sys

    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGKILL))  # 1: PR_SET_PDEATHSIG
