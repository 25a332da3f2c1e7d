"""`reconstruct --mask-background` turns statue masks into COLMAP keypoint masks."""
import cv2
import numpy as np
from click.testing import CliRunner

from heritage3d.cli import main
from heritage3d.core.workspace import Workspace


def test_mask_background_writes_keypoint_masks(small_scene, tmp_path, monkeypatch):
    """The masks are written before SfM and SfM is given them (SfM itself is stood in
    for: this 12-view scene is too wide-baseline for it)."""
    from heritage3d.core.errors import InputError
    from heritage3d.reconstruct.sfm import mapper

    seen = {}

    def fake_sfm(cfg, images, names, infos, out, mask_dir=None):
        seen["mask_dir"] = mask_dir
        seen["mask"] = cv2.imread(str(mask_dir / "view_000.jpg.png"), cv2.IMREAD_UNCHANGED)
        raise InputError("SfM stood in for")

    monkeypatch.setattr(mapper, "run_sfm", fake_sfm)
    ws = tmp_path / "ws"
    r = CliRunner().invoke(main, ["reconstruct", str(small_scene / "images"), "-w", str(ws), "--mask-background",
                                  "--masks", str(small_scene / "gt" / "labels"), "--mask-margin", "4"])
    assert r.exit_code == 2 and "SfM stood in for" in r.output, r.output
    assert seen["mask_dir"] == Workspace(ws).keypoint_masks
    m = seen["mask"]
    lab = cv2.imread(str(small_scene / "gt" / "labels" / "view_000.png"), cv2.IMREAD_UNCHANGED)
    assert m is not None, r.output
    statue = lab != 255
    assert (m[statue] == 255).all()  # the statue is kept
    assert (m == 0).mean() > 0.5  # most of the room is masked out
    assert set(np.unique(m)) <= {0, 255}


def test_mask_background_and_mask_dir_exclude_each_other(small_scene, tmp_path):
    r = CliRunner().invoke(main, ["reconstruct", str(small_scene / "images"), "-w", str(tmp_path / "ws"),
                                  "--mask-background", "--mask-dir", str(tmp_path)])
    assert r.exit_code == 2 and "not both" in r.output


def test_mask_background_without_masks_is_a_one_line_error(small_scene, tmp_path):
    r = CliRunner().invoke(main, ["-q", "reconstruct", str(small_scene / "images"), "-w", str(tmp_path / "ws"),
                                  "--mask-background"])
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 2 and len(lines) == 1 and "no statue masks for --mask-background" in lines[0]
