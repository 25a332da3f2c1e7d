"""Verified pairs of a COLMAP database (keypoints and inlier matches), their relative
rotations estimated again on a model's cameras, and the checks of a model against them
and against another model (:func:`choose`)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pycolmap

from .... import logger
from ....core.geometry import relative_rotation_errors

MIN_CHECK_INLIERS = 30  # pairs with fewer inliers check nothing


def rotation_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def unit_rays(cam: pycolmap.Camera, xy: np.ndarray) -> np.ndarray:
    """(N, 2) pixels -> (N, 3) unit rays in the camera frame."""
    f = np.asarray(cam.cam_from_img(np.ascontiguousarray(xy, np.float64)), np.float64).reshape(-1, 2)
    f = np.column_stack([f, np.ones(len(f))])
    return f / np.linalg.norm(f, axis=1, keepdims=True)


def camera_pose(img: pycolmap.Image) -> tuple[np.ndarray, np.ndarray]:
    """(world-to-camera R (3, 3), camera centre (3,)) of a registered image."""
    p = img.cam_from_world()
    R = p.rotation.matrix()
    return R, -R.T @ np.asarray(p.translation)


class VerifiedPairs:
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


def model_pairs(rec: pycolmap.Reconstruction, dbm: VerifiedPairs, j: int) -> list[tuple[str, int, np.ndarray]]:
    """Image ``j``'s verified pairs with registered images, [(other name, inliers, R of
    cam_other_from_cam_j)], the relative rotations estimated anew on the model's cameras:
    the database's come from the focal-length priors, which can be far off the model's
    focal lengths."""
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
    verified pairs (:func:`model_pairs`); None without such pairs. A right model stays
    within a few degrees, a wrong one is off by tens (docs/reconstruct.md)."""
    dbm = VerifiedPairs(db)
    R = {rec.images[i].name: rec.images[i].cam_from_world().rotation.matrix() for i in rec.reg_image_ids()}
    dis = [rotation_deg(R_o.T @ R[o] @ R[rec.images[j].name].T)
           for j in rec.reg_image_ids() for o, _, R_o in model_pairs(rec, dbm, j) if o < rec.images[j].name]
    return float(np.median(dis)) if dis else None


def disagreement(a: pycolmap.Reconstruction, b: pycolmap.Reconstruction | None) -> float | None:
    """Median difference (deg) of the relative rotations of two models over the pairs of
    views both registered; None when they share fewer than 3 views."""
    if b is None:
        return None
    rot = [{i.name: i.cam_from_world().rotation.matrix() for i in r.images.values() if i.has_pose} for r in (a, b)]
    if len(set(rot[0]) & set(rot[1])) < 3:
        return None
    return float(np.median(relative_rotation_errors(rot[1], rot[0])))


def choose(attempts: list[dict], models: dict, max_disagreement_deg: float, dbs: dict | None = None) -> str:
    """The attempt to keep: the most views; on a tie the earlier of sift, learned, union
    (SIFT is the more accurate on easy scenes, and the union only adds matches where
    SIFT had too few). A learned or union model whose relative rotations disagree with
    SIFT's on the views both registered, or (``dbs``: label -> database) with its own
    verified pairs, is a wrong model (symmetric statues, repeated texture), whatever its
    view count: it is marked ``rejected`` and not kept."""
    for a in attempts:
        rec = models[a["settings"]]
        if a["settings"] == "sift" or rec is None:
            continue
        if models.get("sift") is not None:
            a["disagreement_deg"] = disagreement(models["sift"], rec)
            if a["disagreement_deg"] is not None and a["disagreement_deg"] > max_disagreement_deg:
                a["rejected"] = f"rotations disagree with SIFT's by {a['disagreement_deg']:.1f} deg (median)"
        if "rejected" not in a and dbs:
            a["pair_disagreement_deg"] = pair_consistency_deg(rec, dbs[a["settings"]])
            if a["pair_disagreement_deg"] is not None and a["pair_disagreement_deg"] > max_disagreement_deg:
                a["rejected"] = (f"rotations disagree with its own verified pairs by {a['pair_disagreement_deg']:.1f} "
                                 "deg (median)")
        if "rejected" in a:
            logger.warning("SfM with %s: %s; not kept", a["settings"], a["rejected"])
    kept = [a for a in attempts if "rejected" not in a] or attempts  # one method asked for: its model
    return max(kept, key=lambda a: (a["registered"], -attempts.index(a)))["settings"]
