"""The statue found in a fused cloud whose masks do not say where the statue ends.

Part-only masks (COCO with face, hands, legs... but no ``statue`` class, as most CVAT
or Labelme exports are) make every non-part pixel body, so the fused cloud holds the
room around the statue. The rule (:func:`find_statue`):

1. object-centred region: the cameras look at the statue; the points kept are those
   within ``region`` (0.9) x the 10th-percentile horizontal camera distance of the
   vertical axis through the labelled parts' centroid (walls and far floor lie
   beyond the cameras);
2. ground removal: the dominant upward plane of the region (RANSAC, normals within
   25 deg of the camera up; the floor outweighs a plinth top by its area) and
   everything below it;
3. the dense components (3D connectivity, ``link`` x the voxel) that hold at least
   ``min_part_share`` of the named-part points are the statue (a plinth, connected
   to the feet, stays).

``--keep-surroundings`` switches this off; with a statue mask it is never used.

With a statue mask, :func:`grow_statue` adds what the mask misses: a Mask R-CNN
statue mask is 28x28 cells over the statue's box, and a thin raised arm or a head
falls between them, so those points vote background in most views although the
depth maps hold them.
"""
from __future__ import annotations



import numpy as np

from .. import logger
from ..core.config import Config, setting
from .frame import camera_up, upward_plane


class StatueConfig(Config, name="statue"):
    """Options of finding the statue among its surroundings (fuse, part-only masks)."""

    region: float = setting(0.9, "Share of the near cameras' horizontal distance kept around the statue.")
    link: float = setting(3.0, "Connectivity radius, voxels.")
    min_part_share: float = setting(0.02, "A component is statue when it holds this share of the part points.")
    seed: int = setting(0, "Random seed of the plinth-plane RANSAC.")


def _coarse_components(xyz: np.ndarray, cell: float) -> np.ndarray:
    """(N,) component index of points (N, 3) linked through occupied cells of size
    `cell` that touch (26-neighbourhood): connectivity at a fraction of the cost of
    point pairs on millions of room points."""
    from scipy import sparse
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    keys = np.floor(xyz / cell).astype(np.int64)
    uniq, inv = np.unique(keys, axis=0, return_inverse=True)
    pairs = cKDTree(uniq.astype(float)).query_pairs(np.sqrt(3) + 1e-6, output_type="ndarray")
    g = sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(uniq),) * 2)
    _, comp = connected_components(g, directed=False)
    return comp[inv.ravel()]


def _around(xyz: np.ndarray, centre: np.ndarray, views, region: float):
    """The cameras' up (and its source), ``region`` x the 10th-percentile horizontal camera
    distance of the vertical axis through ``centre`` (3,), and each point's (N, 3)
    horizontal distance from that axis and height above ``centre``."""
    up, up_source, _ = camera_up(views)
    cams = np.array([v.center for v in views]) - centre
    radius = region * float(np.quantile(np.linalg.norm(cams - (cams @ up)[:, None] * up, axis=1), 0.1))
    rel = xyz - centre
    h = rel @ up
    return up, up_source, radius, np.linalg.norm(rel - h[:, None] * up, axis=1), h


def find_statue(xyz: np.ndarray, normals: np.ndarray, label: np.ndarray, views, part_ids,
                voxel: float, cfg: StatueConfig | dict | None = None) -> tuple[np.ndarray, dict]:
    """Which points (N, 3) (normals (N, 3), label ids (N,)) are the statue, from the
    cameras (list of View) and the named parts (`part_ids`, every named label counts
    as foreground, a plinth included). Returns (keep (N,) bool, info dict)."""
    cfg = StatueConfig.from_dict(cfg)
    named = np.isin(label, list(part_ids))
    info = {"points_before": int(len(xyz))}
    if named.sum() < 10:
        logger.warning("statue: fewer than 10 named-part points; the surroundings are kept")
        return np.ones(len(xyz), bool), {**info, "rule": "kept (no named parts)"}
    up, up_source, radius, horiz, _ = _around(xyz, xyz[named].mean(0), views, cfg.region)
    keep = horiz < radius
    info.update({"up_source": up_source, "region_radius": radius, "region_points": int(keep.sum())})
    idx = np.flatnonzero(keep)
    span = float(np.linalg.norm(xyz[named].max(0) - xyz[named].min(0)))
    tol = max(2 * voxel, 2e-3 * span)
    plane = upward_plane(xyz[idx], normals[idx], up, tol, 25.0, 20.0, 300, cfg.seed)
    if plane is not None and plane[1] < float(np.quantile(xyz[named] @ plane[0], 0.01)):
        n, d, _ = plane
        keep &= xyz @ n > d + tol
        info.update({"ground_normal": [float(x) for x in n], "ground_offset": d,
                     "below_ground_removed": int(len(idx) - keep[idx].sum())})
    else:
        info["ground"] = None
    idx = np.flatnonzero(keep)
    comp = _coarse_components(xyz[idx], cfg.link * voxel)
    n_named = np.bincount(comp, weights=named[idx].astype(float), minlength=comp.max() + 1)
    good = n_named >= cfg.min_part_share * named[idx].sum()
    keep[idx[~good[comp]]] = False
    info.update({"components_kept": int(good.sum()), "points_kept": int(keep.sum())})
    logger.info("statue: kept %d of %d points (region r=%.3g, %d component(s))", keep.sum(),
                len(xyz), radius, good.sum())
    return keep, info


def grow_statue(xyz: np.ndarray, statue: np.ndarray, floor: np.ndarray, views, voxel: float,
                cfg: StatueConfig | dict | None = None) -> tuple[np.ndarray, dict]:
    """Points (N, 3) to add to the statue points ``statue`` (N,) bool: those in the 3D
    components (``link`` x the voxel) that hold statue points, among the points higher
    than the lowest of ``floor`` (N,) bool (the statue points that stand on something:
    its figure without the plinth) and within ``region`` x the near cameras' horizontal
    distance of the statue's vertical axis. The floor, the plinth and the room stay
    out; arms and heads the masks missed come in. -> (added (N,) bool, info)."""
    cfg = StatueConfig.from_dict(cfg)
    info = {"statue_points": int(statue.sum())}
    if floor.sum() < 10:
        return np.zeros(len(xyz), bool), {**info, "added": 0}
    _, _, radius, horiz, h = _around(xyz, xyz[floor].mean(0), views, cfg.region)
    near = (horiz < radius) & (h > float(h[floor].min()) + 2 * voxel)
    idx = np.flatnonzero(near | statue)
    comp = _coarse_components(xyz[idx], cfg.link * voxel)
    held = np.bincount(comp, weights=statue[idx].astype(float), minlength=comp.max() + 1)
    added = np.zeros(len(xyz), bool)
    added[idx] = (held[comp] >= cfg.min_part_share * statue.sum()) & ~statue[idx]
    info.update({"region_radius": radius, "candidates": int(near.sum()), "added": int(added.sum())})
    logger.info("statue: %d points the masks called background joined to the statue in 3D", added.sum())
    return added, info


def statue_components(xyz: np.ndarray, voxel: float, link: float = 4.0) -> np.ndarray:
    """(N,) component index of a statue cloud's points (N, 3), linked through cells of
    ``link`` x the voxel (so that depth holes do not split a statue)."""
    return _coarse_components(xyz, link * voxel) if len(xyz) else np.zeros(0, np.int64)


def separate_statues(xyz: np.ndarray, comp: np.ndarray, share: float = 0.25) -> list[np.ndarray]:
    """The statues of a fused statue cloud (N, 3), largest first, as boolean masks (N,):
    the components ``comp`` (:func:`statue_components`) with at least ``share`` of the
    largest one's points and half its extent (a loose fragment is neither). One mask of
    all the points when there is one statue."""
    if len(xyz) == 0:
        return [np.zeros(0, bool)]
    counts = np.bincount(comp)
    order = np.argsort(-counts)

    def extent(c):
        p = xyz[comp == c]
        return float(np.linalg.norm(p.max(0) - p.min(0)))

    big = extent(order[0])
    statues = [c for c in order if counts[c] >= share * counts[order[0]] and extent(c) >= 0.5 * big]
    if len(statues) == 1:
        return [np.ones(len(xyz), bool)]
    return [comp == c for c in statues]


def loose_specks(xyz: np.ndarray, comp: np.ndarray, share: float, gap: float) -> np.ndarray:
    """(N,) bool: the loose specks of one statue's cloud (N, 3): components ``comp``
    (:func:`statue_components`) with fewer than ``share`` of its points that lie farther
    than ``gap`` x the largest component's extent from it (stray depth on the ground, a
    bird). A small piece near the statue (a hand beyond a depth hole) is no speck."""
    from scipy.spatial import cKDTree

    out = np.zeros(len(xyz), bool)
    if len(xyz) == 0:
        return out
    counts = np.bincount(comp)
    main = comp == np.argmax(counts)
    reach = gap * float(np.linalg.norm(xyz[main].max(0) - xyz[main].min(0)))
    small = np.flatnonzero((counts > 0) & (counts < share * len(xyz)))  # ids of a selection may skip
    if not len(small):
        return out
    tree = cKDTree(xyz[main])
    for c in small:
        sel = comp == c
        if np.isinf(tree.query(xyz[sel], distance_upper_bound=reach)[0]).all():
            out |= sel
    return out


def look_centre(views) -> np.ndarray:
    """The point (3,) nearest, in the least-squares sense, to every camera's optical axis
    (views: list of colmap_io.View): the spot the photographer kept in frame."""
    A, b = np.zeros((3, 3)), np.zeros(3)
    for v in views:
        d = v.R[2]  # optical axis (camera +z) in world coordinates
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ v.center
    return np.linalg.lstsq(A, b, rcond=None)[0]


def statue_region(xyz: np.ndarray, views, region: float = 0.5, margin: float = 0.03,
                  bands: int = 8) -> dict | None:
    """The statue's region before any depth map exists, from the sparse points (N, 3) and
    the cameras (list of colmap_io.View): a stack of ``bands`` vertical cylinders about one
    axis (up from :func:`camera_up`), so that a slim figure on a wide boulder is not
    bounded by the boulder's width all the way up.

    1. axis: the vertical line through :func:`look_centre` (the cameras look at the statue);
    2. the sparse points within ``region`` x the 10th-percentile horizontal camera distance
       of the axis (buildings, trees and sky lie beyond the cameras or have no points);
    3. their 1st-99th height percentiles, split into ``bands`` equal slices; each slice's
       axis goes through the horizontal median of its points, its radius is their
       95th-percentile distance from it (an empty slice takes its neighbours' larger
       radius); heights and radii are widened by ``margin`` of the height.

    Returns {"centre" (3,), "up" (3,), "bottom", "top" (heights along up from centre),
    "bands": [(bottom, top, radius, offset (3,) of the slice's axis from centre)],
    "radius" (the largest), "points" (sparse points
    inside), "camera_distance"}, or None with fewer than 20 such points."""
    up, _, _ = camera_up(views)
    centre = look_centre(views)
    cams = np.array([v.center for v in views]) - centre
    dist = float(np.quantile(np.linalg.norm(cams - (cams @ up)[:, None] * up, axis=1), 0.1))
    rel = xyz - centre
    h = rel @ up
    horiz = np.linalg.norm(rel - h[:, None] * up, axis=1)
    near = horiz < region * dist
    if near.sum() < 20:
        return None
    lo, hi = (float(x) for x in np.quantile(h[near], [0.01, 0.99]))
    pad = margin * (hi - lo)
    edges = np.linspace(lo, hi, bands + 1)
    slot = np.clip(np.searchsorted(edges, h[near]) - 1, 0, bands - 1)
    flat = rel[near] - h[near, None] * up  # horizontal offsets from the axis
    centres, radii = np.zeros((bands, 3)), np.full(bands, np.nan)
    for b in range(bands):
        if (slot == b).sum() >= 5:
            centres[b] = np.median(flat[slot == b], axis=0)  # a leaning figure: each slice its own axis
            radii[b] = np.quantile(np.linalg.norm(flat[slot == b] - centres[b], axis=1), 0.95)
    for b in np.flatnonzero(np.isnan(radii)):
        around = radii[max(b - 1, 0):b + 2]
        radii[b] = np.nanmax(around) if np.isfinite(around).any() else np.nanmax(radii)
    radii = np.minimum(radii + pad, region * dist)
    stack = [(float(edges[b] - (pad if b == 0 else 0)), float(edges[b + 1] + (pad if b == bands - 1 else 0)),
              float(radii[b]), centres[b]) for b in range(bands)]
    return {"centre": centre, "up": up, "bottom": lo - pad, "top": hi + pad, "bands": stack,
            "radius": float(radii.max()), "points": int(near.sum()), "camera_distance": dist}
