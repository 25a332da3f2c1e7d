"""``export --format laz``: laspy with lazrs reads back the same points, classes, lookup
and extra bytes as the LAS file, at least 3x smaller."""
from __future__ import annotations

import laspy
import numpy as np

from heritage3d import export


def test_laz_equals_las_and_is_three_times_smaller(ws):
    las_path, laz_path = export.main(None, ws, formats=["las", "laz"], units="mm")
    assert laz_path.suffix == ".laz"
    las, laz = laspy.read(las_path), laspy.read(laz_path, laz_backend=laspy.LazBackend.Lazrs)
    assert laz.header.version == "1.4" and laz.header.point_format.id == 7
    assert laz.header.are_points_compressed and not las.header.are_points_compressed
    assert len(laz.points) == len(las.points) > 1000
    for dim in ("X", "Y", "Z", "red", "green", "blue", "classification", "confidence", "views", "part"):
        np.testing.assert_array_equal(np.asarray(laz[dim]), np.asarray(las[dim]), err_msg=dim)
    np.testing.assert_array_equal(laz.header.scales, las.header.scales)
    np.testing.assert_array_equal(laz.header.offsets, las.header.offsets)
    lookup = [v for v in laz.header.vlrs if type(v).__name__ == "ClassificationLookupVlr"]
    assert lookup and sorted(lookup[0].lookups.items()) == sorted(
        [v for v in las.header.vlrs if type(v).__name__ == "ClassificationLookupVlr"][0].lookups.items())
    assert set(np.unique(laz.classification)) >= {0, 1, 7}  # body, face, plinth
    ratio = las_path.stat().st_size / laz_path.stat().st_size
    assert ratio >= 3, f"LAZ only {ratio:.2f}x smaller than LAS"
