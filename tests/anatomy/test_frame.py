"""The statue frame: up, front and right recovered under a random statue yaw, a tilted
rig (the whole scene rotated) and hand-held cameras, against the synth scene's truth."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from heritage3d.anatomy.frame import angle_deg, camera_up, estimate_frame, mirror_pairs
from heritage3d.core.colmap_io import View, read_views
from heritage3d.core.io import read_json, read_ply
from heritage3d.core.labels import load_schema


def _model(ws):
    p = read_ply(ws / "model" / "points.ply")
    xyz = np.stack([p["x"], p["y"], p["z"]], 1).astype(float)
    nrm = np.stack([p["nx"], p["ny"], p["nz"]], 1).astype(float)
    return xyz, nrm, p["scalar_label"], read_json(ws / "model" / "manifest.json")["voxel_size"]


def _truth(yaw_deg: float, Q=np.eye(3)):
    """synth: z up, the statue faces R_z(yaw) +y, its right is R_z(yaw) +x."""
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    return Q @ [0, 0, 1.0], Q @ [-s, c, 0], Q @ [c, s, 0]


def test_frame_json_written_with_the_known_axes(fused_ws, yaw_deg):
    frame = read_json(fused_ws / "model" / "frame.json")
    up, front, right = _truth(yaw_deg)
    assert angle_deg(np.array(frame["up"]), up) < 5
    assert angle_deg(np.array(frame["front"]), front) < 5
    assert angle_deg(np.array(frame["right"]), right) < 5
    assert frame["front_source"] == "torso+face"
    assert read_json(fused_ws / "model" / "manifest.json")["frame"]["up"] == frame["up"]


@pytest.mark.parametrize("seed", [1, 2])
def test_frame_under_random_tilt_within_5_degrees(fused_ws, yaw_deg, seed):
    """The scene rotated by a random rotation (an SfM frame has no reason to be level)."""
    xyz, nrm, lab, voxel = _model(fused_ws)
    Q = Rotation.random(random_state=seed).as_matrix()
    views = [View(v.name, v.K, v.R @ Q.T, v.t, v.width, v.height)
             for v in read_views(fused_ws / "dense" / "sparse").values()]
    f = estimate_frame(xyz @ Q.T, nrm @ Q.T, lab, views, load_schema(), voxel)
    up, front, right = _truth(yaw_deg, Q)
    assert angle_deg(f.up, up) < 5
    assert angle_deg(f.front, front) < 5
    assert angle_deg(f.right, right) < 5
    np.testing.assert_allclose(np.cross(f.front, f.up), f.right, atol=1e-9)


def test_camera_up_of_a_tilted_ring_and_of_handheld_cameras():
    """Cameras on a ring (radius 3, height jitter 0.1) around a tilted axis, with roll
    jitter of up to 10 deg per camera: the ring normal is the axis within 3 deg (the
    height jitter alone tilts the fitted plane by about 1.5 deg)."""
    from heritage3d.core.geometry import intrinsics, look_at

    rng = np.random.default_rng(0)
    Q = Rotation.from_euler("xyz", [25, -10, 40], degrees=True).as_matrix()
    views = []
    for k, az in enumerate(np.linspace(0, 2 * np.pi, 12, endpoint=False)):
        c = np.array([3 * np.cos(az), 3 * np.sin(az), 1.2 + 0.1 * rng.standard_normal()])
        R, _ = look_at(c, [0, 0, 1.0])
        roll = Rotation.from_euler("z", rng.uniform(-10, 10), degrees=True).as_matrix()
        R = roll @ R @ Q.T
        views.append(View(f"v{k}", intrinsics(500, 500, 320, 240), R, -R @ (Q @ c), 640, 480))
    up, source, _ = camera_up(views)
    assert source == "camera-ring"
    assert angle_deg(up, Q @ [0, 0, 1.0]) < 3.0


@pytest.mark.slow  # renders a second scene
def test_handheld_capture_frame(small_handheld_fused, small_handheld_yaw):
    xyz, nrm, lab, voxel = _model(small_handheld_fused)
    views = list(read_views(small_handheld_fused / "dense" / "sparse").values())
    f = estimate_frame(xyz, nrm, lab, views, load_schema(), voxel)
    up, front, _ = _truth(small_handheld_yaw)
    assert angle_deg(f.up, up) < 5
    assert angle_deg(f.front, front) < 5


def test_mirror_pairs_come_from_the_schema():
    s = load_schema()
    names = {(s.by_id[a].name, s.by_id[b].name) for a, b in mirror_pairs(s)}
    assert names == {("left_hand", "right_hand"), ("left_leg", "right_leg")}


def test_a_kept_frame_decides_the_sides(fused_ws, small_scene, tmp_path):
    """fuse --frame: the frame read back, not estimated; a frame turned to face the other
    way (front and right negated) swaps every hand and leg point's side, exactly."""
    from heritage3d import fuse
    from heritage3d.anatomy.frame import read_frame
    from heritage3d.core.errors import InputError
    from heritage3d.core.io import write_json

    from .conftest import copy_ws

    S = load_schema()
    xyz, _, label, _ = _model(fused_ws)
    centres = {v.name: v.center for v in read_views(fused_ws / "dense" / "sparse").values()}
    kept = read_frame(fused_ws / "model" / "frame.json", xyz, centres)
    assert set(kept.info["camera_centres"]) == set(centres)
    turned = {**kept.to_dict(), "front": list(-kept.front), "right": list(-kept.right)}
    path = write_json(tmp_path / "turned.json", turned)
    ws = copy_ws(fused_ws, tmp_path / "ws")
    fuse.main({"meshes": False, "views": False, "frame": str(path)}, ws,
              annotations=small_scene / "gt" / "annotations.json")
    frame = read_json(ws / "model" / "frame.json")
    np.testing.assert_allclose(frame["front"], -kept.front)
    assert frame["info"]["read_from"] == str(path)
    xyz2, _, label2, _ = _model(ws)
    assert len(xyz2) == len(xyz)
    np.testing.assert_allclose(xyz2, xyz, atol=1e-6)  # the same fusion: only the sides differ
    swap = {S["left_hand"].id: S["right_hand"].id, S["right_hand"].id: S["left_hand"].id,
            S["left_leg"].id: S["right_leg"].id, S["right_leg"].id: S["left_leg"].id}
    sided = np.isin(label, list(swap))
    assert sided.sum() > 100
    assert (label2[sided] == [swap[v] for v in label[sided]]).all()
    assert (label2[~sided] == label[~sided]).all()
    # a frame whose base point lies outside the model: another reconstruction's
    far = write_json(tmp_path / "far.json", {**kept.to_dict(), "origin": list(kept.origin + 100.0)})
    with pytest.raises(InputError, match="far.json: its base point is outside"):
        read_frame(far, xyz, centres)
    # the same statue reconstructed again: its cameras elsewhere in the new coordinates
    moved = {n: [c[0] + 0.05, c[1], c[2]] for n, c in kept.info["camera_centres"].items()}
    other = write_json(tmp_path / "other.json", {**kept.to_dict(), "info": {"camera_centres": moved}})
    with pytest.raises(InputError, match="other.json: made with other cameras .*0.05 apart"):
        read_frame(other, xyz, centres)
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(InputError, match="bad.json: not a statue frame"):
        read_frame(tmp_path / "bad.json", xyz, centres)
