"""Honest reruns: a stage records the config and the inputs it ran with, and a rerun
either reuses an output made from the same ones, or refuses with the changed keys named
(``--overwrite`` recomputes). Never a silent reuse of an output made another way.

Inputs are recorded as real sha256 digests: ``{"path", "sha256"}`` for one file (what
``sha256sum FILE`` prints), ``{"path", "files": {name: sha256}}`` for a set of files.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

from .config import changed_keys, digest
from .errors import ChangedOptions


def file_sha256(path: Path) -> str:
    """The sha256 of a file's bytes (``sha256sum``), read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_record(path: Path, **extra) -> dict:
    """Input record of one file: its resolved path and sha256."""
    return {**extra, "path": str(Path(path).resolve()), "sha256": file_sha256(Path(path))}


def files_record(folder: Path, paths, **extra) -> dict:
    """Input record of a set of files under ``folder``: relative name -> sha256 of each."""
    folder = Path(folder)

    def name(p) -> str:
        p = Path(p)
        return p.relative_to(folder).as_posix() if p.is_relative_to(folder) else p.name
    return {**extra, "path": str(folder.resolve()),
            "files": {name(p): file_sha256(Path(p)) for p in sorted(paths, key=name)}}


def record(conf: dict, inputs: dict) -> dict:
    """What an output records about how it was made (its config and inputs, with digests)."""
    return {"config": conf, "config_sha256": digest(conf), "inputs": inputs, "inputs_sha256": digest(inputs)}


def differences(old: dict, conf: dict, inputs: dict) -> list[str]:
    """Changed config keys (``key (old -> new)``) and changed inputs (``input <name>``)
    between a recorded run ``old`` (see :func:`record`) and this one."""
    changed = changed_keys(old.get("config") or {}, conf)
    before = old.get("inputs") or {}
    changed += [f"input {k}" for k in sorted(set(before) | set(inputs))
                if digest(before.get(k)) != digest(inputs.get(k))]
    return changed


def refuse(stage: str, output: Path, changed: list[str]) -> ChangedOptions:
    """The one-line error of a rerun whose options or inputs changed."""
    shown = "; ".join(changed[:6]) + (f"; and {len(changed) - 6} more" if len(changed) > 6 else "")
    return ChangedOptions(f"{stage}: {output} was made with other options or inputs ({shown}); "
                      "use --overwrite to recompute")
