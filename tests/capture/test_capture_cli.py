import json

import cv2
import numpy as np
from click.testing import CliRunner

from heritage3d.cli import main
from heritage3d.core.io import image_names


def _run(*args):
    return CliRunner().invoke(main, ["-q", "frames", *map(str, args)])


def test_frames_end_to_end_on_the_video(small_video, tmp_path):
    out, report = tmp_path / "sel", tmp_path / "sel.json"
    r = _run(small_video / "video.mp4", "-o", out, "--count", "10", "--strategy", "best-of-n",
             "--masks", small_video / "gt" / "labels", "--report", report)
    assert r.exit_code == 0, r.output
    names = image_names(out)  # the frames (the hidden rerun record aside)
    assert 8 <= len(names) <= 10
    assert all((small_video / "images" / n).exists() for n in names)  # frame names match the GT
    rep = json.loads(report.read_text())
    assert rep["selected"] == names and len(rep["scores"]) == 40
    # the written frame is the decoded video frame of that index
    a = cv2.imread(str(out / names[0])).astype(float)
    b = cv2.imread(str(small_video / "images" / names[0])).astype(float)
    assert np.abs(a - b).mean() < 8


def test_frames_from_a_photo_folder_copies_files(small_video, tmp_path):
    r = _run(small_video / "images", "-o", tmp_path / "sel", "--count", "6", "--strategy", "diverse",
             "--embedding", "pca")
    assert r.exit_code == 0, r.output
    assert len(image_names(tmp_path / "sel")) == 6


def test_corrupt_or_empty_video_is_a_one_line_error(tmp_path):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    for video in (bad, empty):
        r = _run(video, "-o", tmp_path / "out")
        assert r.exit_code == 2
        lines = [ln for ln in r.output.splitlines() if ln.strip()]
        assert lines == [f"error: {video}: not a readable video (no frame could be decoded)"]
        assert not (tmp_path / "out").exists()


def test_missing_source_and_empty_folder(tmp_path):
    r = _run(tmp_path / "nope.mp4", "-o", tmp_path / "out")
    assert r.exit_code == 2 and "no such video or folder" in r.output
    (tmp_path / "empty").mkdir()
    r = _run(tmp_path / "empty", "-o", tmp_path / "out")
    assert r.exit_code == 2 and "has no images" in r.output


def test_non_empty_output_is_refused(small_video, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "x.jpg").write_bytes(b"x")
    r = _run(small_video / "images", "-o", out, "--count", "3")
    assert r.exit_code == 2 and "--overwrite" in r.output
