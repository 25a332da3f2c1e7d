"""An SVG outline read and rasterised independently of :mod:`heritage3d.export.iiif`
(its own parser, matplotlib's point test), to check the IIIF polygons against the label
maps (tests/export, benchmarks/archive.py); no stage uses it."""
from __future__ import annotations

import re

import numpy as np


def polygons_of(svg: str) -> list[np.ndarray]:
    """The closed sub-paths (K, 2) in pixels of the one <path d="M x,y L ... Z ..."> of an
    SvgSelector's SVG document."""
    (d,) = re.findall(r'<path[^>]* d="([^"]+)"', svg)
    return [np.array(re.findall(r"(-?\d+(?:\.\d+)?),(-?\d+(?:\.\d+)?)", s), float)
            for s in d.split("Z") if s.strip()]


def fill(polys: list[np.ndarray], w: int, h: int) -> np.ndarray:
    """(h, w) bool: the pixels whose centre lies inside the polygons (even-odd rule)."""
    from matplotlib.path import Path as MPath

    jj, ii = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    centres = np.stack([jj.ravel(), ii.ravel()], 1)
    inside = np.zeros(w * h, bool)
    for p in polys:
        inside ^= MPath(p).contains_points(centres)
    return inside.reshape(h, w)
