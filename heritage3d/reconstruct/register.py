"""The last views: photos still out after mapping are registered again with relaxed
thresholds (:func:`last_views`), then along a verified pair (:func:`chain_views`), each
new pose checked against its verified pairs (:func:`check_new_views`); every photo that
stays out gets its reason (:func:`why_out`)."""
from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
import pycolmap

from .. import logger
from ..geometry import relative_rotation_errors
from .refine import ba_options

# check_new_views: a relaxed pose is kept when its own rotation agrees with the relative
# rotations of its verified pairs (essential matrices) to within this many degrees
# (median over pairs with at least MIN_CHECK_INLIERS inliers), and its mean
# reprojection error is at most MAX_ERROR_FACTOR x that of the views already in
MAX_ROTATION_DISAGREEMENT_DEG = 5.0
MIN_CHECK_INLIERS = 30
MAX_ERROR_FACTOR = 2.0
# ... and when the bundle adjustment with it moves the views already in by at most this
# (median change of their relative rotations): the poses that were right moved the
# temple ring's views by 0.02-0.51 deg, the wide-baseline set's by 0.04-0.33 deg
MAX_MODEL_SHIFT_DEG = 1.0


def model_shift_deg(before: pycolmap.Reconstruction, after: pycolmap.Reconstruction) -> float:
    """Median change (deg) of the relative rotations of the views registered in both."""
    rot = [{i.name: i.cam_from_world().rotation.matrix() for i in r.images.values() if i.has_pose}
           for r in (before, after)]
    errs = relative_rotation_errors(rot[1], rot[0])
    return float(np.median(errs)) if len(errs) else 0.0


def _rotation_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def check_new_views(rec: pycolmap.Reconstruction, new: list[str], pairs: dict, ref_error: float,
                    what: str = "relaxed pose") -> dict[str, str]:
    """name -> why a newly registered view's pose is rejected ('' = kept): its mean
    reprojection error above MAX_ERROR_FACTOR x ``ref_error`` (px, that of the views
    registered before), or the median disagreement between its relative rotations to
    registered views in the model and their two-view estimates above
    MAX_ROTATION_DISAGREEMENT_DEG (over pairs with MIN_CHECK_INLIERS+ inliers; a view
    with no such pair is rejected)."""
    by_name = {img.name: img for img in rec.images.values() if img.has_pose}
    out = {}
    for n in new:
        img = by_name[n]
        errs = [np.hypot(*(np.asarray(img.project_point(rec.points3D[p.point3D_id].xyz)) - p.xy))
                for p in img.points2D if p.has_point3D()]
        err = float(np.mean(errs)) if errs else np.inf
        R_n = img.cam_from_world().rotation.matrix()
        dis = [_rotation_deg(R_o.T @ by_name[o].cam_from_world().rotation.matrix() @ R_n.T)
               for o, k, R_o in pairs.get(n, []) if R_o is not None and k >= MIN_CHECK_INLIERS
               and o in by_name and o not in new]
        if not errs:
            out[n] = f"{what} rejected: none of its points triangulates with it"
        elif err > MAX_ERROR_FACTOR * max(ref_error, 0.5):
            out[n] = f"{what} rejected: reprojection error {err:.2f} px > {MAX_ERROR_FACTOR} x {ref_error:.2f}"
        elif not dis:
            out[n] = f"{what} rejected: no pair with {MIN_CHECK_INLIERS}+ inliers to a registered view to check it"
        elif np.median(dis) > MAX_ROTATION_DISAGREEMENT_DEG:
            out[n] = (f"{what} rejected: rotation disagrees with its {len(dis)} verified pair(s) by "
                      f"{np.median(dis):.1f} deg (median)")
        else:
            out[n] = ""
    return out


def last_views(conf: dict, rec: pycolmap.Reconstruction, db: Path, folder: Path, names: list[str],
               work: Path, relaxed: pycolmap.IncrementalPipelineOptions) -> tuple[pycolmap.Reconstruction, dict]:
    """Relaxed re-registration of the views still out, continuing the model; each new pose
    is checked (:func:`check_new_views`) and removed when it fails."""
    before = {img.name for img in rec.images.values() if img.has_pose}
    if len(before) == len(names) or conf["mapper"] != "incremental":
        return rec, {}
    t = time.perf_counter()
    ref_error = rec.compute_mean_reprojection_error()
    (work / "in").mkdir(parents=True, exist_ok=True)
    rec.write(str(work / "in"))
    (work / "out").mkdir(parents=True, exist_ok=True)
    models = pycolmap.incremental_mapping(db, folder, work / "out", options=relaxed,
                                          input_path=work / "in")
    trial = max(models.values(), key=lambda r: r.num_reg_images()) if models else None
    if trial is None:
        return rec, {}
    now = {img.name for img in trial.images.values() if img.has_pose}
    if not before <= now:
        logger.warning("relaxed re-registration dropped views of the model: not used")
        return rec, {}
    new = sorted(now - before)
    dbm = _Database(db)
    ids = {img.name: iid for iid, img in trial.images.items()}
    verdict = check_new_views(trial, new, {n: _model_pairs(trial, dbm, ids[n]) for n in new}, ref_error)
    rejected = [n for n, why in verdict.items() if why]
    for n in rejected:
        trial.deregister_frame(trial.images[ids[n]].frame_id)
    if rejected:
        pycolmap.bundle_adjustment(trial, ba_options(free_pp=False))
    kept = [n for n in new if not verdict[n]]
    shift = model_shift_deg(rec, trial)
    if kept and shift > MAX_MODEL_SHIFT_DEG:
        for n in kept:
            verdict[n] = f"relaxed pose rejected: with it the model's views moved by {shift:.2f} deg (median)"
        rejected, kept, trial = rejected + kept, [], rec
    logger.info("last views: %d newly registered with relaxed thresholds, %d kept (%s), %d rejected in %.1f s",
                len(new), len(kept), ", ".join(kept) or "-", len(rejected), time.perf_counter() - t)
    for n in rejected:
        logger.warning("%s: %s", n, verdict[n])
    return (trial if new else rec), {"new": new, "kept": kept, "rejected": {n: verdict[n] for n in rejected},
                                     "model_shift_deg": round(shift, 3),
                                     "seconds": round(time.perf_counter() - t, 2)}


def why_out(db: Path, registered: set[str], out: list[str], rejected: dict) -> dict[str, dict]:
    """For each unregistered photo of ``out``: its best verified pairs (inliers, whether the
    partner is among the ``registered`` names) and a reason."""
    dbm = _Database(db)
    names = {iid: img.name for iid, img in dbm.images.items()}
    table = {n: [] for n in names.values()}
    for (a, b), m in dbm.matches.items():
        table[names[a]].append((names[b], len(m)))
    res = {}
    for n in out:
        pairs = sorted(table.get(n, []), key=lambda x: -x[1])
        best = [{"image": o, "inliers": k, "registered": o in registered} for o, k in pairs[:3]]
        linked = next(((o, k) for o, k in pairs if o in registered and k > 0), None)
        if n in rejected:
            why = rejected[n]
        elif not pairs or pairs[0][1] == 0:
            why = "no verified pair with any other photo"
        elif linked is None:
            why = "its verified pairs are with photos that did not register either (a separate group)"
        else:
            why = (f"the mapper could not register it from its pairs with registered photos (best: "
                   f"{linked[0]}, {linked[1]} inliers)")
        res[n] = {"why": why, "best_pairs": best}
    return res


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


def _unit_rays(cam: pycolmap.Camera, xy: np.ndarray) -> np.ndarray:
    """(N, 2) pixels -> (N, 3) unit rays in the camera frame."""
    f = np.asarray(cam.cam_from_img(np.ascontiguousarray(xy, np.float64)), np.float64).reshape(-1, 2)
    f = np.column_stack([f, np.ones(len(f))])
    return f / np.linalg.norm(f, axis=1, keepdims=True)


def _centre(img: pycolmap.Image) -> tuple[np.ndarray, np.ndarray]:
    """(world-to-camera R (3, 3), camera centre (3,)) of a registered image."""
    p = img.cam_from_world()
    R = p.rotation.matrix()
    return R, -R.T @ np.asarray(p.translation)


class _Database:
    """Keypoints (image id -> (N, 2) px) and verified inlier matches ((a, b) -> (M, 2)
    keypoint indices of a and b, both orders) of a COLMAP database."""

    def __init__(self, db_path: Path):
        d = pycolmap.Database.open(db_path)
        self.images = {i.image_id: i for i in d.read_all_images()}
        self.frames = {f.frame_id: f for f in d.read_all_frames()}
        self.cameras = {c.camera_id: c for c in d.read_all_cameras()}
        self.rigs = {r.rig_id: r for r in d.read_all_rigs()}
        self.keypoints = {i: d.read_keypoints(i)[:, :2].astype(np.float64) for i in self.images}
        pair_ids, geoms = d.read_two_view_geometries()
        d.close()
        self.matches = {}
        for pid, g in zip(pair_ids, geoms):
            m = np.asarray(g.inlier_matches, np.int64).reshape(-1, 2)
            if len(m):
                a, b = pycolmap.pair_id_to_image_pair(pid)
                self.matches[(a, b)], self.matches[(b, a)] = m, m[:, ::-1]

    def add_missing_images(self, rec: pycolmap.Reconstruction) -> None:
        """pycolmap drops unregistered images from a model: put them back, unposed."""
        for iid, im in self.images.items():
            if iid in rec.images:
                continue
            frame = self.frames[im.frame_id]
            if not rec.exists_camera(im.camera_id):  # a camera of its own (--camera-per-image)
                rec.add_camera(self.cameras[im.camera_id])
            if not rec.exists_rig(frame.rig_id):
                rec.add_rig(self.rigs[frame.rig_id])
            if not rec.exists_frame(im.frame_id):
                rec.add_frame(frame)
            new = pycolmap.Image(name=im.name, camera_id=im.camera_id, image_id=iid, frame_id=im.frame_id)
            new.points2D = pycolmap.Point2DList([pycolmap.Point2D(xy) for xy in self.keypoints[iid]])
            rec.add_image(new)


def _baseline_from_model(rec, dbm: _Database, j: int, i: int, Rj, Ci, d) -> tuple[float, int]:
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
            R_o, c_o = _centre(img)
            r_o.append(_unit_rays(rec.cameras[img.camera_id], dbm.keypoints[o][m[:, 0]]) @ R_o)
            C_o.append(np.repeat(c_o[None], len(m), 0))
            u_o.append(dbm.keypoints[j][m[:, 1]])
    X, u = np.reshape(X, (-1, 3)), np.reshape(u, (-1, 2))
    C_o = np.concatenate(C_o) if C_o else np.zeros((0, 3))
    r_o = np.concatenate(r_o) if r_o else np.zeros((0, 3))
    n_o = np.cross(r_o, _unit_rays(cam, np.concatenate(u_o)) @ Rj) if len(r_o) else np.zeros((0, 3))
    r_j = _unit_rays(cam, u) @ Rj if len(u) else np.zeros((0, 3))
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


def _baseline_from_nearby_depths(rec, dbm: _Database, j: int, i: int, m: np.ndarray, R_ji, t_ji,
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
    R_i, c_i = _centre(img)
    z_model = ((np.array([o[1] for o in obs]) - c_i) @ R_i.T)[:, 2]
    tree = cKDTree(np.array([o[0] for o in obs]))
    f_i = _unit_rays(cam_i, dbm.keypoints[i][m[:, 0]])
    f_j = _unit_rays(cam_j, dbm.keypoints[j][m[:, 1]]) @ R_ji  # in camera i's frame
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


def chain_poses(rec: pycolmap.Reconstruction, dbm: _Database, j: int) -> list[dict]:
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
        R_i, C_i = _centre(rec.images[i])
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


def _model_pairs(rec: pycolmap.Reconstruction, dbm: _Database, j: int) -> list[tuple[str, int, np.ndarray]]:
    """Image ``j``'s verified pairs with registered images, [(other name, inliers, R of
    cam_other_from_cam_j)], the relative rotations estimated anew on the model's cameras:
    the database's come from the focal-length priors (Buddha: 3283 px against 1840 px in
    the model, rotations 25 deg apart; temple: 768 px against about 1520 px)."""
    ransac = pycolmap.RANSACOptions()
    ransac.max_error = 2.0
    out = []
    for o in rec.reg_image_ids():
        m = dbm.matches.get((o, j))
        if o == j or m is None or len(m) < MIN_CHECK_INLIERS:
            continue
        est = pycolmap.estimate_relative_pose(rec.cameras[rec.images[o].camera_id], dbm.keypoints[o][m[:, 0]],
                                              rec.cameras[rec.images[j].camera_id], dbm.keypoints[j][m[:, 1]],
                                              ransac)
        if est is not None:
            out.append((rec.images[o].name, len(m), est["cam2_from_cam1"].rotation.matrix().T))
    return out


def pair_consistency_deg(rec: pycolmap.Reconstruction, db: Path) -> float | None:
    """Median disagreement (deg) between the model's relative rotations and those of its
    verified pairs (:func:`_model_pairs`); None without such pairs. Right models measured
    0.09-1.7 deg (Herz-Jesu, Buddha, temple, synthetic, wide-baseline), a wrong union model
    of the dino ring 32 deg."""
    dbm = _Database(db)
    R = {rec.images[i].name: rec.images[i].cam_from_world().rotation.matrix() for i in rec.reg_image_ids()}
    dis = [_rotation_deg(R_o.T @ R[o] @ R[rec.images[j].name].T)
           for j in rec.reg_image_ids() for o, _, R_o in _model_pairs(rec, dbm, j) if o < rec.images[j].name]
    return float(np.median(dis)) if dis else None


def _triangulate(rec: pycolmap.Reconstruction, db: Path, folder: Path, work: Path) -> pycolmap.Reconstruction:
    """New points from every verified match of the registered views, two-view tracks
    included (the mapper skips them, and a chain of photos 40 deg apart has little else)."""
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
    dbm = _Database(db)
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
            why = check_new_views(trial, [name], {name: _model_pairs(trial, dbm, j)}, ref_error,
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
