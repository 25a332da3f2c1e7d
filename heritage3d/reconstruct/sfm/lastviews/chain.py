"""Photos placed one at a time along a verified pair with a registered photo
(:func:`chain_views`): the pair gives the rotation and the direction of the baseline, the
model its length. COLMAP's mapper registers a photo from the 3D points it sees and does
not triangulate matches seen in two photos only, and photos far apart share few others."""
from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
import pycolmap

from .... import logger
from ..refine import ba_options
from .register import MAX_MODEL_SHIFT_DEG, check_new_views, model_shift_deg
from .verified import VerifiedPairs, camera_pose, model_pairs, unit_rays

# chain_views: a view is placed from one verified pair with a registered view when the
# pair's relative pose (re-estimated on the model's cameras, at least CHAIN_MIN_INLIERS
# inliers) leaves one unknown, the length of the baseline, and that length is measured.
CHAIN_MIN_INLIERS = 30
CHAIN_MAX_TRIES = 3  # pairs tried per photo, the best supported first, until one passes the check
CHAIN_MAX_ERROR_PX = 3.0  # a shared point or a match with another registered view agrees
CHAIN_MIN_SUPPORT = 8  # ... this many of them, or else:
NEARBY_RADIUS = 0.05  # x the image's longer side: the model's points around a match
NEARBY_MIN_MATCHES = 20  # matches with at least 2 such points
SCALE_TOLERANCE = 0.05  # relative baseline length of each constraint, and depth below
NEARBY_MIN_SHARE = 0.6  # of those matches agree on the baseline


def _baseline_from_model(rec, dbm: VerifiedPairs, j: int, i: int, Rj, Ci, d) -> tuple[float, int]:
    """Baseline length s (C_j = Ci + s d) that most of j's shared 3D points (reprojection)
    and matches with registered views other than i (angle to the epipolar plane x focal)
    agree with to CHAIN_MAX_ERROR_PX; returns (s, how many agree), (0, 0) without any."""
    cam = rec.cameras[rec.images[j].camera_id]
    X, u, C_o, r_o, u_o = [], [], [], [], []
    for o in rec.reg_image_ids():
        m = dbm.matches.get((o, j))
        if m is None:
            continue
        img = rec.images[o]
        for ko, kj in m:
            p = img.points2D[int(ko)]
            if p.has_point3D():
                X.append(rec.points3D[p.point3D_id].xyz)
                u.append(dbm.keypoints[j][kj])
        if o != i:
            R_o, c_o = camera_pose(img)
            r_o.append(unit_rays(rec.cameras[img.camera_id], dbm.keypoints[o][m[:, 0]]) @ R_o)
            C_o.append(np.repeat(c_o[None], len(m), 0))
            u_o.append(dbm.keypoints[j][m[:, 1]])
    X, u = np.reshape(X, (-1, 3)), np.reshape(u, (-1, 2))
    C_o = np.concatenate(C_o) if C_o else np.zeros((0, 3))
    r_o = np.concatenate(r_o) if r_o else np.zeros((0, 3))
    n_o = np.cross(r_o, unit_rays(cam, np.concatenate(u_o)) @ Rj) if len(r_o) else np.zeros((0, 3))
    r_j = unit_rays(cam, u) @ Rj if len(u) else np.zeros((0, 3))
    # each constraint's own s: the ray of j through X, and the plane of the two rays
    a, b = np.cross(X - Ci, r_j), np.cross(d[None], r_j)
    with np.errstate(divide="ignore", invalid="ignore"):
        s_each = np.concatenate([np.einsum("ij,ij->i", a, b) / np.einsum("ij,ij->i", b, b),
                                 -np.einsum("ij,ij->i", Ci - C_o, n_o) / (n_o @ d)])
    valid = np.isfinite(s_each) & (s_each > 0)
    if not valid.any():
        return 0.0, 0
    f = cam.mean_focal_length()

    def errors(s: float) -> np.ndarray:
        c_j = Ci + s * d
        P = (X - c_j) @ Rj.T
        with np.errstate(divide="ignore", invalid="ignore"):
            px = np.asarray(cam.img_from_cam(np.ascontiguousarray(P), False)).reshape(-1, 2)
        e_pt = np.where(P[:, 2] > 0, np.hypot(*(px - u).T), np.inf)
        # angle of j's ray out of the epipolar plane of the other view's ray, x focal
        e_ep = f * np.abs(np.einsum("ij,ij->i", c_j[None] - C_o, n_o)) / (
            np.linalg.norm(np.cross(c_j[None] - C_o, r_o), axis=1) + 1e-12)
        return np.concatenate([e_pt, e_ep])

    def agreeing(s: float) -> np.ndarray:
        # a constraint supports s when it fits s and would not fit a baseline
        # SCALE_TOLERANCE longer or shorter: one whose error barely changes with s (a
        # point far away, an epipolar plane through both centres) fits any s
        e = errors(s)
        return (e < CHAIN_MAX_ERROR_PX) & (np.minimum(errors(s * (1 - SCALE_TOLERANCE)),
                                                      errors(s * (1 + SCALE_TOLERANCE))) > CHAIN_MAX_ERROR_PX)

    trials = np.unique(np.quantile(s_each[valid], np.linspace(0, 1, min(int(valid.sum()), 200))))
    n, s = max((int(agreeing(s).sum()), s) for s in trials)
    if n:
        s = float(np.median(s_each[agreeing(s)]))
    return float(s), int(agreeing(s).sum())


def _baseline_from_nearby_depths(rec, dbm: VerifiedPairs, j: int, i: int, m: np.ndarray, R_ji, t_ji,
                                 ) -> tuple[float, int, int]:
    """Baseline length from the depths, in view i, of the model's points around each
    match of the pair (within NEARBY_RADIUS of the image size): a surface is continuous,
    so a match triangulated with a unit baseline lies at about their depth. Returns
    (s, matches that agree to SCALE_TOLERANCE, matches with such points)."""
    from scipy.spatial import cKDTree

    img = rec.images[i]
    cam_i, cam_j = rec.cameras[img.camera_id], rec.cameras[rec.images[j].camera_id]
    obs = [(p.xy, rec.points3D[p.point3D_id].xyz) for p in img.points2D if p.has_point3D()]
    if len(obs) < 2:
        return 0.0, 0, 0
    R_i, c_i = camera_pose(img)
    z_model = ((np.array([o[1] for o in obs]) - c_i) @ R_i.T)[:, 2]
    tree = cKDTree(np.array([o[0] for o in obs]))
    f_i = unit_rays(cam_i, dbm.keypoints[i][m[:, 0]])
    f_j = unit_rays(cam_j, dbm.keypoints[j][m[:, 1]]) @ R_ji  # in camera i's frame
    c = -R_ji.T @ t_ji  # j's centre in camera i's frame, unit baseline
    # closest points of the two rays: l_i f_i - l_j f_j ~ c
    bb = np.einsum("ij,ij->i", f_i, f_j)
    den = 1 - bb ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        l_i = (f_i @ c - bb * (f_j @ c)) / den
        l_j = (bb * (f_i @ c) - f_j @ c) / den
    ok = (l_i > 0) & (l_j > 0) & (np.degrees(np.arccos(np.clip(bb, -1, 1))) > 2.0)
    radius = NEARBY_RADIUS * max(cam_i.width, cam_i.height)
    ratios = []
    for k in np.flatnonzero(ok):
        near = tree.query_ball_point(dbm.keypoints[i][m[k, 0]], radius)
        if len(near) >= 2:
            ratios.append(np.median(z_model[near]) / (l_i[k] * f_i[k, 2]))
    if not ratios:
        return 0.0, 0, 0
    ratios = np.asarray(ratios)
    n, s = max((int(np.sum(np.abs(ratios / s - 1) < SCALE_TOLERANCE)), s) for s in ratios)
    return float(np.median(ratios[np.abs(ratios / s - 1) < SCALE_TOLERANCE])), n, len(ratios)


def chain_poses(rec: pycolmap.Reconstruction, dbm: VerifiedPairs, j: int) -> list[dict]:
    """Poses of unregistered image ``j``, one per verified pair with a registered image
    that yields one, the best supported first: [{"pose" (cam_from_world), "via" (name),
    "pair_inliers", "scale_from", "support"}]."""
    found = []
    cam_j = rec.cameras[rec.images[j].camera_id]
    ransac = pycolmap.RANSACOptions()
    ransac.max_error = 2.0
    for i in rec.reg_image_ids():
        m = dbm.matches.get((i, j))
        if m is None or len(m) < CHAIN_MIN_INLIERS:
            continue
        est = pycolmap.estimate_relative_pose(rec.cameras[rec.images[i].camera_id], dbm.keypoints[i][m[:, 0]],
                                              cam_j, dbm.keypoints[j][m[:, 1]], ransac)
        if est is None or int(np.sum(est["inlier_mask"])) < CHAIN_MIN_INLIERS:
            continue
        m = m[np.asarray(est["inlier_mask"], bool)]
        R_ji = est["cam2_from_cam1"].rotation.matrix()
        t_ji = np.asarray(est["cam2_from_cam1"].translation)
        R_i, C_i = camera_pose(rec.images[i])
        R_j, d = R_ji @ R_i, -R_i.T @ R_ji.T @ t_ji  # j's rotation; its centre is C_i + s d
        s, n = _baseline_from_model(rec, dbm, j, i, R_j, C_i, d)
        how = "shared points and other views"
        if n < CHAIN_MIN_SUPPORT:
            s, n, tried = _baseline_from_nearby_depths(rec, dbm, j, i, m, R_ji, t_ji)
            how = "nearby depths"
            if tried < NEARBY_MIN_MATCHES or n < NEARBY_MIN_SHARE * tried:
                continue
        found.append({"pose": pycolmap.Rigid3d(pycolmap.Rotation3d(R_j), -R_j @ (C_i + s * d)),
                      "via": rec.images[i].name, "pair_inliers": len(m), "scale_from": how, "support": n})
    return sorted(found, key=lambda p: -p["support"])


def _triangulate(rec: pycolmap.Reconstruction, db: Path, folder: Path, work: Path) -> pycolmap.Reconstruction:
    """New points from every verified match of the registered views, two-view tracks
    included (the mapper skips them, and a chain of photos far apart has little else)."""
    op = pycolmap.IncrementalPipelineOptions()
    tri = op.triangulation
    tri.ignore_two_view_tracks = False
    op.triangulation = tri
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    return pycolmap.triangulate_points(rec, db, folder, work, clear_points=False, options=op)


def chain_views(rec: pycolmap.Reconstruction, db: Path, folder: Path, work: Path) -> tuple[pycolmap.Reconstruction, dict]:
    """Register the views still out one at a time along verified pairs (:func:`chain_poses`),
    the best supported photo first; each pose is followed by triangulation and bundle
    adjustment and checked (:func:`check_new_views`), up to CHAIN_MAX_TRIES of a photo's
    pairs; a photo whose poses all fail is not tried again.
    Photos that form their own group of the mapper join the model this way."""
    d = pycolmap.Database.open(db)
    complete = rec.num_reg_images() == d.num_images()
    d.close()
    if complete:
        return rec, {}
    t = time.perf_counter()
    dbm = VerifiedPairs(db)
    ref_error = rec.compute_mean_reprojection_error()
    before = rec
    rec = _triangulate(pycolmap.Reconstruction(rec), db, folder, work)
    kept, rejected = {}, {}
    while True:
        dbm.add_missing_images(rec)
        reg = set(rec.reg_image_ids())
        found = {j: c for j in dbm.images if j not in reg and dbm.images[j].name not in rejected
                 for c in [chain_poses(rec, dbm, j)] if c}
        if not found:
            break
        j = max(found, key=lambda k: found[k][0]["support"])
        name = dbm.images[j].name
        for pose in found[j][:CHAIN_MAX_TRIES]:
            trial = pycolmap.Reconstruction(rec)
            frame = trial.frames[trial.images[j].frame_id]
            frame.rig_from_world = pose["pose"]
            trial.register_frame(frame.frame_id)
            trial = _triangulate(trial, db, folder, work)
            pycolmap.bundle_adjustment(trial, ba_options(free_pp=False))
            why = check_new_views(trial, [name], {name: model_pairs(trial, dbm, j)}, ref_error,
                                  "pose along a pair")[name]
            pose["model_shift_deg"] = round(model_shift_deg(rec, trial), 3)
            if not why and pose["model_shift_deg"] > MAX_MODEL_SHIFT_DEG:
                why = f"pose along a pair rejected: with it the model's views moved by {pose['model_shift_deg']:.2f} deg"
            if not why:
                break
        if why:
            rejected[name] = why
            logger.warning("%s: %s", name, why)
        else:
            rec = trial
            kept[name] = {k: v for k, v in pose.items() if k != "pose"}
            logger.info("%s registered along its pair with %s (baseline from %s: %d agree)", name,
                        pose["via"], pose["scale_from"], pose["support"])
    if not kept:
        rec = before  # unchanged, without the two-view tracks
    return rec, {"kept": kept, "rejected": rejected, "seconds": round(time.perf_counter() - t, 2)}
