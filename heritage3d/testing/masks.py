"""COCO mask variants for measuring anatomy in 3D (benchmarks/anatomy.py, tests); no stage uses them.

- :func:`side_free`: both members of every mirror pair given the left member's
  category (all hands ``left_hand``...), as a segmenter without sides would say;
- :func:`swap_sides`: left <-> right swapped in a random share of the images;
- :func:`part_only`: the ``statue`` instances removed (most CVAT/Labelme exports).
"""
from __future__ import annotations

import copy

import numpy as np

from ..anatomy.frame import mirror_pairs
from ..core.labels import LabelSchema


def side_free(coco: dict, schema: LabelSchema) -> dict:
    """Copy of a COCO dict with each pair's right member relabelled as its left one."""
    to_left = {b: a for a, b in mirror_pairs(schema)}
    out = copy.deepcopy(coco)
    for a in out["annotations"]:
        a["category_id"] = to_left.get(a["category_id"], a["category_id"])
    return out


def swap_sides(coco: dict, schema: LabelSchema, share: float = 0.5, seed: int = 0) -> tuple[dict, list[str]]:
    """Copy with the mirror categories swapped in round(share x images) images drawn at
    random (seeded); returns (coco, names of the swapped images)."""
    mm = schema.mirror_map()
    out = copy.deepcopy(coco)
    ids = sorted(im["id"] for im in out["images"])
    rng = np.random.default_rng(seed)
    chosen = set(rng.choice(ids, int(round(share * len(ids))), replace=False).tolist()) if ids else set()
    for a in out["annotations"]:
        if a["image_id"] in chosen:
            a["category_id"] = mm.get(a["category_id"], a["category_id"])
    names = sorted(im["file_name"] for im in out["images"] if im["id"] in chosen)
    return out, names


def part_only(coco: dict, schema: LabelSchema) -> dict:
    """Copy without the ``statue`` instances (and category)."""
    out = copy.deepcopy(coco)
    out["annotations"] = [a for a in out["annotations"] if a["category_id"] != schema.statue.id]
    out["categories"] = [c for c in out.get("categories", []) if c["id"] != schema.statue.id]
    return out
