"""The label schema: part ids, names, colours and mirror partners.

This is the only module that reads the schema file; every stage asks it for
labels. The default schema is ``heritage3d/core/labels.yaml``, package data and the one
copy of the schema (annotations/README.md documents it); users pass their own with
``--labels``.
"""
from __future__ import annotations

import zipfile
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from .errors import InputError
from .io import read_yaml

DEFAULT_SCHEMA = Path(__file__).with_name("labels.yaml")
BACKGROUND = 255  # label-map value for "not statue"
BODY = 0  # label-map value for statue surface with no named part


@dataclass(frozen=True)
class Label:
    id: int
    name: str
    color: tuple[int, int, int]
    mirror: str | None = None
    in_statue: bool = True  # False: indexed as a part but outside the statue mask (a plinth)


@dataclass(frozen=True)
class LabelSchema:
    """Parts (ids 1..254), the `body` label (0) and the whole-object `statue` class."""

    parts: tuple[Label, ...]
    body: Label
    statue: Label
    source: str = "<memory>"

    # ---- lookup -------------------------------------------------------
    @cached_property
    def by_name(self) -> dict[str, Label]:
        return {lab.name: lab for lab in (self.body, self.statue, *self.parts)}

    @cached_property
    def by_id(self) -> dict[int, Label]:
        return {lab.id: lab for lab in (self.body, *self.parts)}

    @property
    def part_ids(self) -> list[int]:
        return [p.id for p in self.parts]

    @property
    def part_names(self) -> list[str]:
        return [p.name for p in self.parts]

    @property
    def outside_ids(self) -> list[int]:
        """Parts that are not part of the statue object (``in_statue: false``, e.g. a plinth)."""
        return [p.id for p in self.parts if not p.in_statue]

    def statue_mask(self, labels: np.ndarray) -> np.ndarray:
        """Label map (H, W) uint8 -> (H, W) bool: the statue object (body and its parts,
        without the background and the parts outside the statue, such as a plinth)."""
        return (labels != BACKGROUND) & ~np.isin(labels, self.outside_ids)

    def __getitem__(self, name: str) -> Label:
        try:
            return self.by_name[name]
        except KeyError:
            raise InputError(f"{self.source}: no label named {name!r} "
                             f"(known: {', '.join(self.by_name)})") from None

    # ---- derived tables ------------------------------------------------
    def categories(self) -> list[dict]:
        """COCO ``categories``: the parts, then the whole-object statue class."""
        return [{"id": lab.id, "name": lab.name, "supercategory": "statue"}
                for lab in (*self.parts, self.statue)]

    def mirror_map(self) -> dict[int, int]:
        """id -> id of its mirror partner (identity for unmirrored labels)."""
        out = {lab.id: lab.id for lab in (self.body, self.statue, *self.parts)}
        for p in self.parts:
            if p.mirror:
                out[p.id] = self[p.mirror].id
        return out

    def palette(self) -> np.ndarray:
        """(256, 3) uint8 colours indexed by label-map value; background is black."""
        pal = np.zeros((256, 3), np.uint8)
        for lab in (self.body, *self.parts):
            pal[lab.id] = lab.color
        return pal

    def to_dict(self) -> dict:
        def d(lab: Label) -> dict:
            out = {"id": lab.id, "name": lab.name, "color": list(lab.color), "mirror": lab.mirror}
            return out if lab.in_statue else {**out, "in_statue": False}
        return {"body": d(self.body), "statue": d(self.statue), "parts": [d(p) for p in self.parts]}


def _label(entry: dict, where: str) -> Label:
    try:
        color = tuple(int(c) for c in entry.get("color", (128, 128, 128)))
        lab = Label(int(entry["id"]), str(entry["name"]), color, entry.get("mirror"),
                    bool(entry.get("in_statue", True)))
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{where}: bad label entry {entry!r} ({exc})") from None
    if len(color) != 3 or not all(0 <= c <= 255 for c in color):
        raise InputError(f"{where}: label {lab.name!r} colour must be three values 0..255")
    return lab


def schema_from_dict(data: dict, source: str = "<memory>") -> LabelSchema:
    if not isinstance(data, dict) or "parts" not in data:
        raise InputError(f"{source}: a label schema needs a 'parts' list")
    parts = tuple(_label(e, source) for e in data["parts"])
    body = _label(data.get("body", {"id": BODY, "name": "body"}), source)
    statue = _label(data.get("statue", {"id": max((p.id for p in parts), default=0) + 1,
                                        "name": "statue"}), source)
    if body.id != BODY:
        raise InputError(f"{source}: the body label must have id {BODY}")
    ids = [p.id for p in parts] + [statue.id]
    names = [p.name for p in parts] + [body.name, statue.name]
    if len(set(ids)) != len(ids) or len(set(names)) != len(names):
        raise InputError(f"{source}: label ids and names must be unique")
    if not all(1 <= i <= 254 for i in ids):
        raise InputError(f"{source}: part and statue ids must be in 1..254 (0 and 255 are reserved)")
    for p in parts:
        if not p.in_statue and p.mirror is not None:
            raise InputError(f"{source}: {p.name!r} is outside the statue (in_statue: false) and cannot mirror")
        if p.mirror is not None and p.mirror not in names:
            raise InputError(f"{source}: {p.name!r} mirrors unknown label {p.mirror!r}")
    return LabelSchema(parts, body, statue, source)


def load_schema(path: str | Path | None = None) -> LabelSchema:
    """Read a schema file (YAML or JSON); ``None`` gives the default schema."""
    path = Path(path) if path else DEFAULT_SCHEMA
    return schema_from_dict(read_yaml(path, "label schema"), str(path))


def load_probs(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a segment-stage probability file ``SEG/probs/<stem>.npz`` -> (probs float32
    (K, H, W) in [0, 1], label_ids int64 (K,)): channel k holds the probability of label
    ``label_ids[k]`` (BACKGROUND 255, BODY 0, part ids), in no promised order. The one
    reader of these files; a bad file is an InputError naming it."""
    try:
        with np.load(path) as z:
            probs, ids = z["probs"], z["label_ids"]
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as exc:  # short or foreign files
        raise InputError(f"{path}: not a segments probability file ({exc})") from None
    if probs.ndim != 3 or probs.dtype != np.uint8 or ids.shape != (probs.shape[0],):
        raise InputError(f"{path}: probs must be uint8 (K, H, W) with K label_ids")
    return probs.astype(np.float32) / 255.0, ids.astype(np.int64)
