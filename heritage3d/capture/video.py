"""Frames from a video file (OpenCV) or a folder of photos, read as a stream so that a
long video never has to fit in memory: one pass to score the frames, one to write
the selected ones."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from .. import logger
from ..core.errors import InputError
from ..core.io import image_names


def frame_name(index: int) -> str:
    """File name of video frame ``index`` (0-based decode order)."""
    return f"frame_{index:04d}.jpg"


class FrameSource:
    """A video file or a folder of images; frames come as (index, name, BGR (H, W, 3) uint8)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        if not self.path.exists():
            raise InputError(f"{self.path}: no such video or folder")
        self.is_video = self.path.is_file()
        if self.is_video:
            # keep FFmpeg's own complaints about a broken file off the terminal: the
            # InputError below is the one line the user gets
            level = os.environ.get("OPENCV_FFMPEG_LOGLEVEL")
            os.environ["OPENCV_FFMPEG_LOGLEVEL"] = "-8"
            cap = cv2.VideoCapture(str(self.path))
            if level is None:
                del os.environ["OPENCV_FFMPEG_LOGLEVEL"]
            else:
                os.environ["OPENCV_FFMPEG_LOGLEVEL"] = level
            ok = cap.isOpened()
            good = ok and cap.read()[0]
            self.fps = float(cap.get(cv2.CAP_PROP_FPS)) if ok else 0.0
            cap.release()
            if not good:
                raise InputError(f"{self.path}: not a readable video (no frame could be decoded)")
            self.names = None  # known after the first full pass
        else:
            self.names = image_names(self.path)
            if not self.names:
                raise InputError(f"{self.path}: folder has no images")
            self.fps = 0.0

    def frames(self, wanted: set[int] | None = None) -> Iterator[tuple[int, str, np.ndarray]]:
        """Every frame in order, or only the indices in ``wanted``. Unreadable photos in a
        folder are skipped with a warning; a video stops at its first undecodable frame."""
        if self.is_video:
            cap = cv2.VideoCapture(str(self.path))
            i = 0
            try:
                while True:
                    if wanted is not None and i > max(wanted, default=-1):
                        break
                    if wanted is None or i in wanted:
                        ok, frame = cap.read()
                    else:
                        ok, frame = cap.grab(), None  # skip decoding to the image
                    if not ok:
                        break
                    if frame is not None:
                        yield i, frame_name(i), frame
                    i += 1
            finally:
                cap.release()
            if wanted is None:
                self.names = [frame_name(k) for k in range(i)]
            return
        for i, name in enumerate(self.names):
            if wanted is not None and i not in wanted:
                continue
            frame = cv2.imread(str(self.path / name), cv2.IMREAD_COLOR)
            if frame is None:
                logger.warning("%s: unreadable image, skipped", self.path / name)
                continue
            yield i, name, frame
