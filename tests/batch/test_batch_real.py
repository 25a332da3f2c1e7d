"""``heritage3d batch`` with the real pipeline (SfM, plane sweep, fusion, export) on a
2-worker LocalCluster: 3 small statues + 1 broken, killed after the first finishes,
restarted. Several minutes on 2 cores, hence slow."""
from __future__ import annotations

import json

import pandas as pd
import pytest

from .conftest import (FAST, batch_args, broken_statue, check_resumed, heritage3d_cli,
                       kill_after_first_and_restart, render, write_manifest)

pytestmark = pytest.mark.slow


def test_real_collection_killed_and_resumed(tmp_path):
    # seeds 1 and 2 registered 23/24 and 24/24 views here
    scenes = [render(tmp_path / f"scene{s}", s, 24, 560, 420) for s in (1, 2, 3)]
    rows = [{"statue_id": f"real_{i}", "images": sc / "images", "annotations": sc / "gt" / "annotations.json",
             "room": f"R{i % 2}"} for i, sc in enumerate(scenes)]
    rows.insert(1, {"statue_id": "broken", "images": broken_statue(scenes[0], tmp_path / "broken"),
                    "annotations": scenes[0] / "gt" / "annotations.json", "room": "R9"})
    manifest = write_manifest(tmp_path / "collection.csv", rows)
    conf = tmp_path / "conf.yaml"
    conf.write_text(json.dumps({"pipeline": {"reconstruct": FAST, "fuse": {"meshes": False}}}))  # JSON is YAML
    out = tmp_path / "out"
    first, second, snap = kill_after_first_and_restart(batch_args(manifest, out, conf), out, "real_0", 900)
    check_resumed(first, second, snap, out, "real_0")

    rec = pd.read_parquet(out / "batch.parquet").set_index("statue_id")
    assert list(rec.loc[["real_0", "real_1", "real_2"], "status"]) == ["ok"] * 3, rec.to_string()
    assert rec.loc["broken", "status"] == "failed" and rec.loc["broken", "stage"] == "reconstruct"
    assert (rec.loc[["real_0", "real_1", "real_2"], "seconds_reconstruct"] > 1).all()
    statues = pd.read_parquet(sorted((out / "catalogue" / "statues").glob("*.parquet")))
    assert (statues["views_registered"] >= 20).all(), statues.to_string()
    views = pd.read_parquet(sorted((out / "catalogue" / "views").glob("*.parquet")))
    assert views.groupby("statue_id").size().to_dict() == dict(zip(statues["statue_id"], statues["views_registered"]))
    own = pd.concat([pd.read_csv(out / "statues" / f"real_{i}" / "model" / "parts.csv") for i in range(3)])
    r = heritage3d_cli("catalogue", out, "query", "--csv", "SELECT count(*) AS n FROM parts WHERE points >= 50")
    assert r.communicate(timeout=60)[0].split() == ["n", str(int((own["points"] >= 50).sum()))]
