"""`reconstruct --mask-background` turns statue masks into COLMAP keypoint masks."""
import cv2
import numpy as np
from click.testing import CliRunner

from heritage3d.cli import main


def test_mask_background_writes_keypoint_masks(small_scene, tmp_path, monkeypatch):
    """The masks are written before SfM and SfM is given them (SfM itself is stood in
    for: this 12-view scene is too wide-baseline for it)."""
    import heritage3d.reconstruct as reconstruct
    import heritage3d.reconstruct.report as report
    from heritage3d.core.io import write_json

    calls = []

    def fake_sfm(conf, images, workspace, overwrite=False):
        calls.append(conf)
        write_json(workspace / "report" / "sfm.json", {})
        return workspace

    monkeypatch.setattr(reconstruct, "main", fake_sfm)
    monkeypatch.setattr(report, "table", lambda record: "sfm table")
    ws = tmp_path / "ws"
    r = CliRunner().invoke(main, ["reconstruct", str(small_scene / "images"), "-w", str(ws), "--mask-background",
                                  "--masks", str(small_scene / "gt" / "labels"), "--mask-margin", "4"])
    assert r.exit_code == 0, r.output
    assert len(calls) == 1 and calls[0]["mask_dir"] == str(ws / "keypoint_masks")
    m = cv2.imread(str(ws / "keypoint_masks" / "view_000.jpg.png"), cv2.IMREAD_UNCHANGED)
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
