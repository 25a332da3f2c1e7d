"""An SVG outline read and rasterised independently of :mod:`heritage3d.export.iiif`
(its own parser, scanline crossings), to check the IIIF polygons against the label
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
    """(h, w) bool: the pixels whose centre lies inside the polygons (even-odd rule), by
    scanline crossings: each edge toggles, on every pixel row whose centre line it
    crosses (half-open in y), the pixels left of the crossing."""
    inside = np.zeros((h, w), bool)
    yc, xc = np.arange(h) + 0.5, np.arange(w) + 0.5
    for p in polys:
        for (x0, y0), (x1, y1) in zip(p, np.roll(p, -1, 0)):
            rows = np.flatnonzero((yc >= min(y0, y1)) & (yc < max(y0, y1)))
            if y0 == y1 or not len(rows):
                continue
            cross = x0 + (yc[rows] - y0) * (x1 - x0) / (y1 - y0)
            for r, c in zip(rows, np.searchsorted(xc, cross)):  # c: the centres left of the crossing
                inside[r, :c] ^= True
    return inside
