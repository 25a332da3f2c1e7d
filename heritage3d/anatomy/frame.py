"""The statue's own frame: *up*, *front*, *right* = front x up and the sagittal plane.

Rules (docs/anatomy.md; benchmarks/anatomy.py measures them):

up
    1. from the cameras: the normal of the plane through the camera centres (the
       capture ring), signed like the mean camera up (image -y), when the centres
       are spread in two directions and thin in the third (smallest / middle
       singular value < 0.5); else the mean camera up itself;
    2. then, when the dense points hold an upward plane (RANSAC on the points whose
       normals lie within 25 deg of the camera up) with at least 2 % of the points
       and within 15 deg of the camera up, that plane's normal wins: the ground or
       the plinth top is level to a fraction of a degree, hand-held cameras are not.
front
    1. lateral axis: the major horizontal principal axis of the body points in the
       torso band (between the top of the lowest mirror pair, the legs, and the
       bottom of the face; 55-75 % of the height without them), refined to the normal
       of the vertical plane of best mirror symmetry of the whole model, plinth
       included (:func:`symmetry_plane`), when the torso is clearly wider than deep
       (eigenvalue ratio >= 1.3) or that symmetry is strong (score >= 0.5); the
       front is the perpendicular on the face's side of the body axis (``torso+face``);
    2. a torso that is not wider than deep: the face's horizontal offset from the
       body axis (``face``);
    3. no face: the lateral axis with its sign left open; :mod:`.sides` then picks
       the sign that agrees best with the 2D votes (``2d-votes``); without a
       lateral axis either the sides stay those of the 2D votes (``none``).
right
    front x up (a statue facing +y with z up has its anatomical right at +x).
sagittal plane
    through the body axis (horizontal median of the torso band), normal = right.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path


import numpy as np

from .. import logger
from ..core.config import Config, setting
from ..core.errors import InputError
from ..core.labels import BODY, LabelSchema


class FrameConfig(Config, name="frame"):
    """Options of the statue frame (up, front, sagittal plane) estimated during fuse."""

    ring_planarity: float = setting(0.5, "Camera centres: smallest / middle singular value below this = a ring.")
    plane_normal_deg: float = setting(25.0, "RANSAC candidates: normals within this of the camera up.")
    plane_max_deg: float = setting(15.0, "An upward plane must be within this of the camera up to win...")
    plane_min_share: float = setting(0.02, "... and hold this share of the points.")
    plane_iters: int = setting(300, "RANSAC iterations of the upward plane.")
    torso_ratio: float = setting(1.3, "Torso band eigenvalue ratio for a lateral axis.")
    seed: int = setting(0, "Random seed of the RANSAC.")


@dataclass
class Frame:
    """Unit vectors (3,) up, front, right (world coordinates) and the sagittal plane
    (point `origin` (3,) on the body axis at the base, normal `right`). `height`: the
    statue's extent along up above the base; `body_width`: the torso band's lateral
    extent (5-95 % quantiles), both in scene units."""

    up: np.ndarray
    front: np.ndarray | None
    right: np.ndarray | None
    origin: np.ndarray
    height: float
    body_width: float
    up_source: str
    front_source: str
    lateral: np.ndarray | None = None  # the lateral axis, sign possibly open (front_source 2d-votes)
    info: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, np.ndarray):
                d[k] = [float(x) for x in v]
        d["sagittal_plane"] = None if self.right is None else {
            "point": [float(x) for x in self.origin], "normal": [float(x) for x in self.right]}
        return d

    def with_front(self, front: np.ndarray, source: str) -> "Frame":
        front = _unit(front - (front @ self.up) * self.up)
        return Frame(self.up, front, np.cross(front, self.up), self.origin, self.height, self.body_width,
                     self.up_source, source, self.lateral, dict(self.info))


def read_frame(path: Path, xyz: np.ndarray, centres: dict[str, np.ndarray]) -> Frame:
    """The frame a fusion saved (``WS/model/frame.json``, :meth:`Frame.to_dict`) for the
    model points xyz (N, 3) seen by cameras with these centres (photo name -> (3,)):
    refused when its base point lies outside the points' bounding box or the cameras it
    recorded (``info.camera_centres``) are not these, i.e. a frame of another
    reconstruction, whose coordinates differ."""
    from ..core.io import read_json

    try:
        d = read_json(path)
        vec = lambda k: None if d.get(k) is None else np.asarray(d[k], float)  # noqa: E731
        frame = Frame(vec("up"), vec("front"), vec("right"), vec("origin"), float(d["height"]),
                      float(d["body_width"]), str(d["up_source"]), str(d["front_source"]), vec("lateral"),
                      {**(d.get("info") or {}), "read_from": str(path)})
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: not a statue frame ({type(exc).__name__}: {exc})") from None
    if len(xyz) and not ((frame.origin >= xyz.min(0)) & (frame.origin <= xyz.max(0))).all():
        raise InputError(f"{path}: its base point is outside this model's points (a frame of another "
                         "reconstruction?)")
    saved = frame.info.get("camera_centres") or {}
    common = sorted(set(saved) & set(centres))
    if saved and centres:
        scale = float(np.linalg.norm(xyz.max(0) - xyz.min(0))) if len(xyz) else 1.0
        off = max((float(np.linalg.norm(np.asarray(saved[n]) - centres[n])) for n in common), default=np.inf)
        if off > 1e-3 * scale:
            raise InputError(f"{path}: made with other cameras than this workspace's ("
                             + (f"a camera centre {off:.3g} apart" if common else "no photo in common")
                             + "): a frame of another reconstruction")
    return frame


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-12)


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(_unit(a) @ _unit(b), -1, 1))))


def camera_up(views, planarity: float = 0.5) -> tuple[np.ndarray, str, dict]:
    """Up (3,) from the cameras (list of colmap_io.View): the capture ring's normal
    signed like the mean image-up, or the mean image-up when the centres are not a
    ring. Returns (up, source, info)."""
    mean_up = _unit(sum(-v.R[1] for v in views))  # image -y in world coordinates
    centres = np.array([v.center for v in views])
    info = {"mean_camera_up": mean_up.tolist(), "cameras": len(views)}
    if len(views) >= 3:
        _, s, vt = np.linalg.svd(centres - centres.mean(0), full_matrices=False)
        ratio = float(s[2] / max(s[1], 1e-12)) if len(s) == 3 else 1.0
        info["ring_planarity"] = ratio
        if ratio < planarity and s[1] > 1e-9:
            n = vt[2] if vt[2] @ mean_up > 0 else -vt[2]
            info["ring_vs_mean_deg"] = angle_deg(n, mean_up)
            return _unit(n), "camera-ring", info
    return mean_up, "camera-up", info


def upward_plane(xyz: np.ndarray, normals: np.ndarray, up: np.ndarray, tol: float, normal_deg: float,
                 max_deg: float, iters: int, seed: int):
    """RANSAC plane (``iters`` draws, ``seed``) among the points (N, 3) whose normals
    (N, 3) lie within ``normal_deg`` of `up`, its normal within ``max_deg`` of up, inliers
    within ``tol``. Returns (normal (3,) signed like up, offset d with n.x = d, inlier
    mask (N,)) or None."""
    cand = np.flatnonzero(normals @ up > np.cos(np.radians(normal_deg)))
    if len(cand) < 50:
        return None
    rng = np.random.default_rng(seed)
    P = xyz[cand]
    best, best_n = None, 0
    cos_max = np.cos(np.radians(max_deg))
    for _ in range(iters):
        a, b, c = P[rng.choice(len(P), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-12:
            continue
        n = _unit(n)
        n = n if n @ up > 0 else -n
        if n @ up < cos_max:
            continue
        k = int((np.abs(P @ n - n @ a) < tol).sum())
        if k > best_n:
            best, best_n = (n, float(n @ a)), k
    if best is None:
        return None
    n, d = best
    for _ in range(2):  # least-squares refit on the inliers
        inl = np.abs(P @ n - d) < tol
        c = P[inl].mean(0)
        _, _, vt = np.linalg.svd(P[inl] - c, full_matrices=False)
        n = vt[2] if vt[2] @ up > 0 else -vt[2]
        d = float(n @ c)
    inliers = np.zeros(len(xyz), bool)
    inliers[cand[np.abs(P @ n - d) < tol]] = True
    return n, d, inliers


def symmetry_plane(pts: np.ndarray, origin: np.ndarray, up: np.ndarray, lateral: np.ndarray,
                   voxel: float, height: float, search_deg: float, samples: int = 4000):
    """The vertical plane of best mirror symmetry of points (N, 3): normal within
    `search_deg` of `lateral` (both horizontal, (3,)), through `origin` moved along the
    normal by up to 5 % of `height`. Score = 1 - mean truncated squared distance of
    the mirrored points to the points (truncated at max(3 voxels, 1 % of height), in
    units of it) (robust to an asymmetric pose: a raised arm
    only lowers the score). Returns (normal (3,), origin (3,), score)."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(0)
    sub = pts[rng.choice(len(pts), min(samples, len(pts)), replace=False)]
    tree = cKDTree(pts)
    tol = max(3 * voxel, 0.01 * height)
    fwd = np.cross(up, lateral)

    def score(theta, off):
        n = np.cos(theta) * lateral + np.sin(theta) * fwd
        o = origin + off * n
        mirrored = sub - 2 * ((sub - o) @ n)[:, None] * n
        d, _ = tree.query(mirrored, distance_upper_bound=tol)
        # truncated quadratic: smooth near the optimum, blind to what has no mirror image
        return float(1 - (np.minimum(d, tol) ** 2).mean() / tol ** 2), n, o

    best = (-1.0, lateral, origin)
    step = np.radians(2.0)
    for theta in np.arange(-np.radians(search_deg), np.radians(search_deg) + 1e-9, step):
        for off in np.linspace(-0.05, 0.05, 5) * height:
            s = score(theta, off)
            if s[0] > best[0]:
                best, best_t, best_o = s, theta, off
    for theta in best_t + np.radians(np.arange(-2.0, 2.01, 0.25)):  # refine
        for off in best_o + np.linspace(-0.0125, 0.0125, 5) * height:
            s = score(theta, off)
            if s[0] > best[0]:
                best = s
    return best[1], best[2], best[0]


def mirror_pairs(schema: LabelSchema) -> list[tuple[int, int]]:
    """(left id, right id) of each mirror pair of the schema, each pair once. The left
    member is the one whose name says ``left`` (else the first of the pair)."""
    out, seen = [], set()
    for p in schema.parts:
        if not p.mirror or p.mirror == p.name or p.name in seen:
            continue
        q = schema[p.mirror]
        seen |= {p.name, q.name}
        a, b = (q, p) if ("left" in q.name.lower() and "left" not in p.name.lower()) else (p, q)
        out.append((a.id, b.id))
    return out


def _torso_band(h: np.ndarray, label: np.ndarray, schema: LabelSchema, base: float, height: float,
                free: np.ndarray, face: np.ndarray, info: dict) -> np.ndarray:
    """(N,) bool: the body points among ``free`` (the points above the base in no named
    part; heights h (N,) along up) in the torso band, between the top of the lowest mirror
    pair (the legs) and the face's bottom (55-75 % of the height where they are missing);
    every ``free`` point at 55-75 % when the band holds fewer than 30 body points.
    Records the band in ``info``."""
    pairs = [(l, r) for l, r in mirror_pairs(schema) if np.isin(label, (l, r)).sum() >= 30]
    lo, hi = base + 0.55 * height, base + 0.75 * height
    if pairs:
        lowest = min(pairs, key=lambda p: np.median(h[np.isin(label, p)]))
        lo = max(lo - 0.2 * height, float(np.quantile(h[np.isin(label, lowest)], 0.98)))
    if face.sum() >= 10:
        hi = min(hi + 0.2 * height, float(np.quantile(h[face], 0.02)))
    band = free & (label == BODY) & (h >= lo) & (h <= hi)
    if band.sum() < 30:
        band = free & (h >= base + 0.55 * height) & (h <= base + 0.75 * height)
    info.update({"band": [lo - base, hi - base], "band_points": int(band.sum())})
    return band


def _with_front(frame: Frame, face_xyz: np.ndarray | None, info: dict) -> Frame:
    """The frame with its front: perpendicular to the lateral axis on the face's side
    (``torso+face``), the face's horizontal offset without a lateral axis (``face``), or,
    with no face (``face_xyz`` None), the lateral axis with its sign left to the 2D votes."""
    up, lateral = frame.up, frame.lateral
    if face_xyz is not None:
        off = face_xyz.mean(0) - frame.origin
        off = off - (off @ up) * up
        info["face_offset"] = float(np.linalg.norm(off))
        if lateral is not None:
            fwd = np.cross(up, lateral)  # perpendicular to the lateral axis, horizontal
            return frame.with_front(fwd if fwd @ off > 0 else -fwd, "torso+face")
        if np.linalg.norm(off) > 1e-9:
            return frame.with_front(off, "face")
    elif lateral is not None:
        frame.front_source = "2d-votes"  # the sign is left to the 2D votes (sides.assign_sides)
    return frame


def estimate_frame(xyz: np.ndarray, normals: np.ndarray, label: np.ndarray, views,
                   schema: LabelSchema, voxel: float, cfg: FrameConfig | dict | None = None) -> Frame:
    """The statue frame from the model points xyz (N, 3) with normals (N, 3) and label
    ids (N,), the cameras (list of View) and the schema; see the module doc."""
    cfg = FrameConfig.from_dict(cfg)
    up, up_source, info = camera_up(views, cfg.ring_planarity)
    if len(xyz) < 30:  # nothing to measure: the cameras' up, no front
        return Frame(up, None, None, xyz.mean(0) if len(xyz) else np.zeros(3), 0.0, 0.0, up_source, "none",
                     None, info)
    tol = max(2 * voxel, 1e-3 * float(np.linalg.norm(xyz.max(0) - xyz.min(0))))
    plane = upward_plane(xyz, normals, up, tol, cfg.plane_normal_deg, cfg.plane_max_deg, cfg.plane_iters, cfg.seed)
    base = None
    if plane is not None and plane[2].sum() >= cfg.plane_min_share * len(xyz):
        info["plane_vs_camera_deg"] = angle_deg(plane[0], up)
        info["plane_points"] = int(plane[2].sum())
        up, base = plane[0], plane[1]
        up_source = "plane"
    h = xyz @ up
    named = np.isin(label, schema.part_ids)
    plinth = label == schema.by_name["plinth"].id if "plinth" in schema.by_name else np.zeros(len(h), bool)
    if base is None:
        base = float(h[~plinth].min()) if (~plinth).any() else float(h.min())
    above = (h > base + tol) & ~plinth
    top = float(h[above].max()) if above.any() else float(h.max())
    height = top - base
    face = label == schema.by_name["face"].id if "face" in schema.by_name else np.zeros(len(h), bool)
    band = _torso_band(h, label, schema, base, height, above & ~named, face, info)
    # horizontal basis (e1, e2) orthogonal to up
    e1 = _unit(np.cross(up, [1.0, 0, 0] if abs(up[0]) < 0.9 else [0, 1.0, 0]))
    e2 = np.cross(up, e1)
    pts = xyz[band] if band.sum() >= 30 else xyz[above]
    if len(pts) < 3:  # nothing above the base (e.g. a segmenter that found only the plinth)
        pts = xyz
    q = np.stack([pts @ e1, pts @ e2], 1)
    centre2 = np.median(q, 0)
    origin = centre2[0] * e1 + centre2[1] * e2 + base * up
    evals, evecs = np.linalg.eigh(np.cov((q - centre2).T)) if len(q) > 2 else (np.ones(2), np.eye(2))
    ratio = float(evals[1] / max(evals[0], 1e-12))
    lateral = _unit(evecs[0, 1] * e1 + evecs[1, 1] * e2)
    lat_coord = (pts - origin) @ lateral
    body_width = float(np.quantile(lat_coord, 0.95) - np.quantile(lat_coord, 0.05)) if len(pts) else 0.0
    info["torso_ratio"] = ratio
    has_axis = ratio >= cfg.torso_ratio
    # the mirror-symmetry plane refines the lateral axis (arms bias the PCA); the plinth takes
    # part: it is usually aligned with the figure, and steadies the plane on asymmetric poses
    if len(xyz) >= 100:
        lateral, origin, score = symmetry_plane(xyz, origin, up, lateral, voxel, height,
                                                30.0 if has_axis else 90.0)
        info["symmetry_score"] = score
        has_axis = has_axis or score >= 0.5
        lat_coord = (pts - origin) @ lateral
        body_width = float(np.quantile(lat_coord, 0.95) - np.quantile(lat_coord, 0.05))
    frame = Frame(up, None, None, origin, height, body_width, up_source, "none",
                  lateral if has_axis else None, info)
    frame = _with_front(frame, xyz[face] if face.sum() >= 10 else None, info)
    logger.info("frame: up from %s, front from %s (torso ratio %.2f)", frame.up_source,
                frame.front_source, ratio)
    return frame
