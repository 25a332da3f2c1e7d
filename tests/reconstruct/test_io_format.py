"""Our depth/normal/consistency files are COLMAP dense arrays that pycolmap reads back."""
from __future__ import annotations

import cv2
import numpy as np
import pycolmap
from numpy.testing import assert_array_equal

from heritage3d.core.colmap_io import read_array
from heritage3d.core.workspace import Workspace


def test_depth_maps_read_back_by_pycolmap(small_ws):
    stereo = Workspace(small_ws).stereo
    files = sorted((stereo / "depth_maps").glob("*.geometric.bin"))
    assert len(files) >= 22  # registered views of the 24
    for path in files[:3]:
        ours = read_array(path)
        dm = pycolmap.DepthMap()
        dm.read(str(path))
        assert_array_equal(dm.to_array(), ours)
        assert (ours > 0).mean() > 0.05
        name = path.name[: -len(".geometric.bin")]
        img_h, img_w = cv2.imread(str(Workspace(small_ws).images / name)).shape[:2]
        assert ours.shape == (img_h, img_w)
        nm = pycolmap.NormalMap()
        nm.read(str(stereo / "normal_maps" / path.name))
        normals = nm.to_array()
        assert normals.shape == (img_h, img_w, 3)
        norm = np.linalg.norm(normals, axis=-1)
        np.testing.assert_allclose(norm[ours > 0], 1.0, atol=1e-4)
        assert (norm[ours == 0] == 0).all()
        count = read_array(stereo / "consistency_maps" / path.name)
        assert (count[ours > 0] >= 2).all() and (count[ours == 0] == 0).all()
