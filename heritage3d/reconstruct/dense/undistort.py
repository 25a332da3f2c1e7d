"""Undistortion into a COLMAP dense workspace (pycolmap.undistort_images)."""
from __future__ import annotations

from pathlib import Path

import pycolmap


def undistort(sparse: Path, images: Path, out: Path, max_size: int, num_threads: int = -1) -> Path:
    """Write ``out/images/`` (undistorted, longest side <= max_size), ``out/sparse/``
    (PINHOLE model) and ``out/stereo/`` (COLMAP's patch-match/fusion configs)."""
    opts = pycolmap.UndistortCameraOptions()
    opts.max_image_size = int(max_size)
    pycolmap.undistort_images(out, sparse, images, undistort_options=opts, num_threads=num_threads)
    for sub in ("depth_maps", "normal_maps", "consistency_maps"):
        (out / "stereo" / sub).mkdir(parents=True, exist_ok=True)
    return out
