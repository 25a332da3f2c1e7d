"""The collection of ``heritage3d batch``: one :class:`Statue` per row.

A collection is either a folder with one sub-folder of photos per statue (the
sub-folder's name is the statue id; a sub-folder holding an ``images/`` folder, as
``heritage3d synth`` writes, uses that, and its ``gt/annotations.json`` or
``annotations.json`` when present), or a CSV / Parquet manifest with the columns
``statue_id, images`` and optionally ``video, annotations, model``; every other
column is metadata copied into the catalogue. Relative paths in a manifest are
relative to the manifest's folder.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..core.errors import InputError
from ..core.io import image_names

REQUIRED = ("statue_id", "images")
OPTIONAL = ("video", "annotations", "model")
# a statue id becomes a folder name and a catalogue file name
_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")


@dataclass(frozen=True)
class Statue:
    statue_id: str
    images: Path | None
    video: Path | None = None
    annotations: Path | None = None
    model: Path | None = None
    metadata: dict = field(default_factory=dict)


def _blank(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v)) or (isinstance(v, str) and not v.strip())


def _path(v, base: Path) -> Path | None:
    if _blank(v):
        return None
    p = Path(str(v).strip()).expanduser()
    return p if p.is_absolute() else base / p


def _plain(v):
    """Manifest cell -> a Parquet-friendly scalar (NaN -> None, numpy scalars -> Python)."""
    if _blank(v):
        return None
    return v.item() if hasattr(v, "item") else v


def read_collection(collection: Path) -> list[Statue]:
    """The statues of a collection folder or manifest file (see the module doc), in
    manifest / name order. One-line :class:`InputError` for a missing required column,
    a duplicate or unusable ``statue_id``, or an empty collection."""
    collection = Path(collection)
    if collection.is_dir():
        statues = _from_folder(collection)
    elif collection.is_file():
        statues = _from_manifest(collection)
    else:
        raise InputError(f"{collection}: no such collection folder or manifest")
    if not statues:
        raise InputError(f"{collection}: the collection holds no statue")
    return statues


def _from_folder(folder: Path) -> list[Statue]:
    statues = []
    for sub in sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")):
        images = sub / "images" if (sub / "images").is_dir() else sub
        ann = next((a for a in (sub / "gt" / "annotations.json", sub / "annotations.json") if a.is_file()), None)
        _check_id(sub.name, folder)
        statues.append(Statue(sub.name, images, annotations=ann))
    return statues


def _from_manifest(path: Path) -> list[Statue]:
    import pandas as pd

    try:
        if path.suffix.lower() == ".parquet":
            table = pd.read_parquet(path)
        elif path.suffix.lower() in (".csv", ".txt"):
            table = pd.read_csv(path, dtype={"statue_id": str})
        else:
            raise InputError(f"{path}: a manifest must be .csv or .parquet")
    except InputError:
        raise
    except Exception as exc:  # pandas / pyarrow parse errors of many kinds
        raise InputError(f"{path}: cannot read the manifest ({str(exc).splitlines()[0]})") from None
    missing = [c for c in REQUIRED if c not in table.columns]
    if "images" in missing and "video" in table.columns:
        missing.remove("images")  # a video-only manifest: frames are selected from the videos
    if missing:
        raise InputError(f"{path}: manifest lacks the column(s) {', '.join(missing)} "
                         f"(needs {', '.join(REQUIRED)}; optional {', '.join(OPTIONAL)})")
    ids = table["statue_id"].astype(str).str.strip()
    dup = ids[ids.duplicated()].unique().tolist()
    if dup:
        raise InputError(f"{path}: duplicate statue_id {', '.join(dup[:5])}")
    base = path.parent
    meta_cols = [c for c in table.columns if c not in (*REQUIRED, *OPTIONAL)]
    statues = []
    for row, sid in zip(table.to_dict("records"), ids):
        _check_id(sid, path)
        images, video = _path(row.get("images"), base), _path(row.get("video"), base)
        if images is None and video is None:
            raise InputError(f"{path}: statue {sid} has neither images nor video")
        statues.append(Statue(sid, images, video, _path(row.get("annotations"), base), _path(row.get("model"), base),
                              {c: _plain(row[c]) for c in meta_cols}))
    return statues


def _check_id(sid: str, where: Path) -> None:
    if not _ID.fullmatch(sid):
        raise InputError(f"{where}: statue_id {sid!r} is not usable as a folder name "
                         "(letters, digits, '.', '_', '-'; at most 128)")


def check_inputs(st: Statue, default_model: Path | None) -> str | None:
    """Why this statue cannot start (a missing photo folder, no masks source), or None.
    Checked per statue so that one bad row is recorded as failed and the rest go on."""
    if st.video is not None:
        if not st.video.exists():
            return f"{st.video}: no such video"
    elif not st.images.is_dir():
        return f"{st.images}: no such folder of photos"
    elif not image_names(st.images):
        return f"{st.images}: no images in the folder"
    if st.model is None and st.annotations is None and default_model is None:
        return "no segmenter (--model or the manifest's model column) and no annotations"
    for p in (st.model, st.annotations):
        if p is not None and not p.exists():
            return f"{p}: no such file"
    return None
