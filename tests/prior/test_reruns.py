"""The prior's rerun record (OUT/segments.json): the same rerun skips, a changed option or
photo is refused naming it, overwrite redoes."""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from heritage3d.core.errors import ChangedOptions
from heritage3d.core.io import read_json
from heritage3d.prior import main
from heritage3d.prior.models import installed

pytestmark = pytest.mark.skipif(not installed(), reason="pose-prior models not installed (heritage3d install-models)")


def test_prior_reruns_skip_refuse_or_redo(tmp_path):
    imgs = tmp_path / "images"
    imgs.mkdir()
    Image.fromarray(np.full((120, 160, 3), 128, np.uint8)).save(imgs / "wall.png")
    out = main({"threads": 1}, imgs, tmp_path / "prior")
    record = read_json(out / "segments.json")
    assert record["stage"] == "prior" and record["config"]["min_score"] == 0.5 and "threads" not in record["config"]
    assert set(record["inputs"]) == {"photos", "models"} and record["found"] == 0
    stamp = (out / "segments.json").stat().st_mtime_ns
    main({"threads": 2}, imgs, out)  # threads: how fast, not what
    assert (out / "segments.json").stat().st_mtime_ns == stamp
    with pytest.raises(ChangedOptions, match=r"^prior: .*prior was made with other options or inputs "
                                             r"\(min_score \(0\.5 -> 0\.6\)\); use --overwrite"):
        main({"min_score": 0.6}, imgs, out)
    main({"min_score": 0.6}, imgs, out, overwrite=True)
    assert read_json(out / "segments.json")["config"]["min_score"] == 0.6
    Image.fromarray(np.full((120, 160, 3), 30, np.uint8)).save(imgs / "wall.png")
    with pytest.raises(ChangedOptions, match=r"\(input photos\)"):
        main({"min_score": 0.6}, imgs, out)
