"""Honest reruns: a stage records the config and the inputs it ran with, and a rerun
either reuses an output made from the same ones, or refuses with the changed keys named
(``--overwrite`` recomputes). Never a silent reuse of an output made another way.

Inputs are recorded as real sha256 digests: ``{"path", "sha256"}`` for one file (what
``sha256sum FILE`` prints), ``{"path", "files": {name: sha256}}`` for a set of files.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

from .. import __version__
from .config import changed_keys, digest
from .errors import ChangedOptions
from .io import read_json, write_json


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


def unchanged_files(saved: dict | None, key: str) -> tuple[Path, set[str]] | None:
    """(folder, the names whose bytes are still those recorded) of the :func:`files_record`
    under input ``key`` of a saved record (None when there is none or the folder is gone):
    where a later stage finds the very files an earlier one read."""
    rec = ((saved or {}).get("inputs") or {}).get(key) or {}
    folder = Path(rec["path"]) if rec.get("path") else None
    if folder is None or not folder.is_dir():
        return None
    same = {n for n, sha in (rec.get("files") or {}).items()
            if (folder / n).is_file() and file_sha256(folder / n) == sha}
    return folder, same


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


class Rerun:
    """The one rerun record of a stage's output: the options that decide it, its inputs'
    digests and the heritage3d version, in a JSON file beside the output.

    A stage builds one with :meth:`of` before it computes and asks :meth:`plan`:

    - ``"run"``: nothing was made yet, or ``overwrite``: compute (the stage clears its
      old output), then :meth:`save`;
    - ``"same"``: the output was made with these options, inputs and version: the stage
      skips, or resumes what a killed run left undone (dense views, propagated labels);
    - otherwise one line (:class:`ChangedOptions`) naming the changed keys; an output
      that exists with no record (an older heritage3d, or files put there by hand) is
      refused too, never silently reused.
    """

    def __init__(self, stage: str, path: Path, output: Path, config: dict, inputs: dict):
        self.stage, self.path, self.output = stage, Path(path), Path(output)
        self.config, self.inputs = config, inputs

    @classmethod
    def of(cls, stage: str, path: Path, output: Path, cfg, inputs: dict) -> "Rerun":
        """The record of ``cfg`` (a :class:`~.config.Config`; its ``rerun=False`` fields
        are left out) and ``inputs`` (see :func:`file_record`, :func:`files_record`)."""
        return cls(stage, path, output, type(cfg).outcome(cfg.to_dict()), inputs)

    def saved(self) -> dict | None:
        """The record on disk, or None."""
        return read_json(self.path) if self.path.exists() else None

    def changed(self, old: dict) -> list[str]:
        """What differs between the record ``old`` and this run."""
        out = differences(old, self.config, self.inputs)
        if old.get("version") != __version__:
            out.append(f"heritage3d version ({old.get('version')!r} -> {__version__!r})")
        return out

    def plan(self, overwrite: bool = False, output_exists: bool | None = None) -> str:
        """``"run"`` or ``"same"`` (see the class); raises :class:`ChangedOptions`.
        ``output_exists`` (default: ``output`` exists and, if a folder, is not empty)
        decides whether a missing record means a fresh start or an unexplained output."""
        if overwrite:
            return "run"
        old = self.saved()
        if old is None:
            if output_exists is None:
                output_exists = self.output.exists() and (not self.output.is_dir() or any(self.output.iterdir()))
            if output_exists:
                raise ChangedOptions(f"{self.stage}: {self.output} exists and no record says how it was made; "
                                     "use --overwrite to recompute")
            return "run"
        changed = self.changed(old)
        if changed:
            raise refuse(self.stage, self.output, changed)
        return "same"

    def save(self, path: Path | None = None, /, **extra) -> None:
        """Write the record (atomically), with ``extra`` keys (files written, timings), to
        its file or to ``path`` (inside an output written under a temporary name, so that
        the record appears with it)."""
        write_json(Path(path) if path is not None else self.path,
                   {"stage": self.stage, "version": __version__, **record(self.config, self.inputs), **extra})
