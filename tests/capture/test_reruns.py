"""frames' rerun record (OUT/.frames.json, hidden so the folder stays a photo folder): the
same rerun skips, a changed option or source is refused naming it, overwrite redoes."""
from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from heritage3d.capture import main
from heritage3d.core.errors import ChangedOptions
from heritage3d.core.io import image_names, read_json


@pytest.fixture
def photos(small_video, tmp_path):
    """A copy of the synthetic video's frames (the test changes one)."""
    return shutil.copytree(small_video / "images", tmp_path / "photos")


def test_frames_reruns_skip_refuse_or_redo(photos, tmp_path):
    out = main({"count": 2, "strategy": "nth"}, photos, tmp_path / "sel")
    record = read_json(out / ".frames.json")
    assert record["stage"] == "frames" and record["config"]["count"] == 2 and len(image_names(out)) == 2
    assert record["selected"] == image_names(out)
    stamp = (out / ".frames.json").stat().st_mtime_ns
    assert main({"count": 2, "strategy": "nth"}, photos, out) == out
    assert (out / ".frames.json").stat().st_mtime_ns == stamp
    with pytest.raises(ChangedOptions, match=r"^frames: .*sel was made with other options or inputs "
                                             r"\(count \(2 -> 3\)\); use --overwrite"):
        main({"count": 3, "strategy": "nth"}, photos, out)
    main({"count": 3, "strategy": "nth"}, photos, out, overwrite=True)
    assert len(image_names(out)) == 3 and read_json(out / ".frames.json")["config"]["count"] == 3
    cv2.imwrite(str(photos / "frame_0000.jpg"), np.zeros((40, 60, 3), np.uint8))
    with pytest.raises(ChangedOptions, match=r"\(input source\)"):
        main({"count": 3, "strategy": "nth"}, photos, out)


def test_an_output_made_by_hand_is_refused(photos, tmp_path):
    (tmp_path / "sel").mkdir()
    (tmp_path / "sel" / "mine.jpg").write_bytes(b"x")
    with pytest.raises(ChangedOptions, match="exists and no record says how it was made"):
        main({"count": 2}, photos, tmp_path / "sel")
    assert image_names(tmp_path / "sel") == ["mine.jpg"]
