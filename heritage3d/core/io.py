"""Small I/O helpers: outputs appear under their final name only when complete."""
from __future__ import annotations

import contextlib
import glob
import json
import os
import shutil
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement

from .errors import InputError

IMAGE_EXTS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


def read_yaml(path: str | Path, what: str):
    """Parse a YAML (or JSON) file; a one-line InputError naming the file and ``what`` it
    should be when it cannot be read or parsed."""
    import yaml

    path = Path(path)
    try:
        return yaml.safe_load(path.read_text())
    except OSError as exc:
        raise InputError(f"{path}: cannot read {what} ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise InputError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None


def image_names(folder: Path) -> list[str]:
    """Sorted names of the image files directly in ``folder`` (hidden files skipped)."""
    return sorted(p.name for p in Path(folder).iterdir()
                  if p.is_file() and p.suffix.lower() in IMAGE_EXTS and not p.name.startswith("."))


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def pid_alive(pid: int) -> bool:
    """Whether a process of this id runs on this host (someone else's counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clear_stale(out: Path, prefix: str | None = None, suffix: str = "") -> None:
    """Remove the temporary siblings of ``out`` (``<prefix><pid><suffix>``, by default
    ``.<name>.tmp-<pid>``) that killed writers left behind: their pid is gone, so they
    can never be completed."""
    out = Path(out)
    prefix = f".{out.name}.tmp-" if prefix is None else prefix
    if not out.parent.is_dir():
        return
    for p in out.parent.glob(f"{glob.escape(prefix)}*{glob.escape(suffix)}"):
        pid = p.name[len(prefix):len(p.name) - len(suffix)]
        if pid.isdigit() and int(pid) != os.getpid() and not pid_alive(int(pid)):
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_dir(out: Path, overwrite: bool = False):
    """Yield a temporary sibling folder; on success it replaces ``out``. A non-empty
    ``out`` without ``overwrite`` is refused before anything is written."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise InputError(f"{out}: exists and is not empty (use --overwrite)")
    tmp = _tmp_name(out)
    clear_stale(out)
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.is_dir():
        shutil.rmtree(out)
    elif out.exists():
        out.unlink()
    tmp.rename(out)


@contextlib.contextmanager
def atomic_file(path: Path):
    """Yield a temporary path beside ``path``; renamed onto it on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    clear_stale(path, f".{path.stem}.tmp-", path.suffix)
    try:
        yield tmp
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)


def write_json(path: Path, data) -> Path:
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(data, indent=1))
    return path


def read_json(path: Path):
    try:
        return json.loads(Path(path).read_text())
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: malformed JSON ({exc.msg} at line {exc.lineno})") from None


def write_ply(path: Path, fields: dict[str, np.ndarray]) -> Path:
    """Binary PLY with one vertex property per field (dtype kept)."""
    n = len(next(iter(fields.values())))
    arr = np.empty(n, [(k, np.asarray(v).dtype.str if np.asarray(v).dtype != np.float64 else "<f4")
                       for k, v in fields.items()])
    for k, v in fields.items():
        arr[k] = v
    with atomic_file(path) as tmp:
        PlyData([PlyElement.describe(arr, "vertex")]).write(str(tmp))
    return path


def read_ply(path: Path) -> dict[str, np.ndarray]:
    try:
        v = PlyData.read(str(path))["vertex"].data
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(f"{path}: not a readable point PLY ({exc})") from None
    return {k: np.asarray(v[k]) for k in v.dtype.names}
