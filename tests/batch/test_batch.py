"""``heritage3d batch`` end to end on a 2-worker LocalCluster: 3 tiny statues + 1 broken,
killed (SIGTERM) after the first statue finishes, restarted, then queried."""
from __future__ import annotations


import pandas as pd
import pytest
from click.testing import CliRunner

from heritage3d.cli import main as cli

from .conftest import (batch_args, broken_statue, check_resumed, heritage3d_cli, kill_after_first_and_restart,
                       mtimes, seed_workspace, write_manifest)

PERIODS = ["archaic", "classical", "classical"]


@pytest.fixture(scope="module")
def run(tiny_scenes, tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("batch")
    out = root / "out"
    rows = []
    for i, scene in enumerate(tiny_scenes):
        seed_workspace(scene, out / "statues" / f"statue_{i}")
        rows.append({"statue_id": f"statue_{i}", "images": scene / "images",
                     "annotations": scene / "gt" / "annotations.json", "period": PERIODS[i]})
    rows.append({"statue_id": "broken", "images": broken_statue(tiny_scenes[0], root / "broken"),
                 "annotations": tiny_scenes[0] / "gt" / "annotations.json", "period": "unknown"})
    manifest = write_manifest(root / "collection.csv", rows)
    conf = root / "conf.yaml"
    conf.write_text("pipeline: {fuse: {meshes: false}}\n")  # Poisson meshes are not what is tested here

    first, second, snap = kill_after_first_and_restart(batch_args(manifest, out, conf), out, "statue_0")
    return {"root": root, "out": out, "manifest": manifest, "conf": conf, "first": first, "second": second,
            "snap": snap, "scenes": tiny_scenes}


def test_killed_batch_resumes_without_recomputing(run):
    check_resumed(run["first"], run["second"], run["snap"], run["out"], "statue_0")


def test_three_finish_and_the_broken_one_is_recorded(run):
    rec = pd.read_parquet(run["out"] / "batch.parquet").set_index("statue_id")
    assert sorted(rec.index) == ["broken", "statue_0", "statue_1", "statue_2"]
    assert (rec.loc[["statue_0", "statue_1", "statue_2"], "status"] == "ok").all()
    bad = rec.loc["broken"]
    assert bad["status"] == "failed" and bad["stage"] == "reconstruct"
    assert "broken" in bad["error"] and "image" in bad["error"] and "\n" not in bad["error"]
    assert (rec.loc[["statue_0", "statue_1", "statue_2"], "seconds_fuse"] > 0).all()
    assert (rec["peak_rss_mb"] > 50).all() and (rec.loc[["statue_0", "statue_1", "statue_2"], "cpu_fuse"] > 0).all()
    log = (run["out"] / "statues" / "statue_1" / "batch.log").read_text()
    assert "stage fuse (threads 1: OMP_NUM_THREADS=1 torch=1," in log  # --threads reached the worker
    assert "3 ok" in run["second"][1] and "1 failed" in run["second"][1]


def test_catalogue_holds_the_parts_of_the_three(run):
    out = run["out"]
    parts = pd.read_parquet(sorted((out / "catalogue" / "parts").glob("*.parquet")))
    assert sorted(set(parts["statue_id"])) == ["statue_0", "statue_1", "statue_2"]
    for sid, group in parts.groupby("statue_id"):
        own = pd.read_csv(out / "statues" / sid / "model" / "parts.csv")
        assert len(group) == len(own) and group["points"].sum() == own["points"].sum()
    statues = pd.read_parquet(sorted((out / "catalogue" / "statues").glob("*.parquet")))
    assert list(statues["period"]) == PERIODS
    assert (statues["points"] > 1000).all() and (statues["masks"] == "annotations").all()


def _catalogue(*args) -> str:
    """``heritage3d catalogue ...`` in this process (the CLI command itself, via click)."""
    r = CliRunner().invoke(cli, ["catalogue", *map(str, args)])
    assert r.exit_code == 0, r.output
    return r.output


def test_sql_through_the_cli_counts(run):
    out = run["out"]
    own = pd.concat([pd.read_csv(out / "statues" / f"statue_{i}" / "model" / "parts.csv") for i in range(3)])
    expected = int((own["label"] == "left_leg").sum())
    assert expected >= 3  # every statue has a left leg
    text = _catalogue(out, "query", "SELECT count(*) AS n FROM parts WHERE label = 'left_leg'")
    assert text.split() == ["n", str(expected)]
    text = _catalogue(out, "query", "--csv", "SELECT s.period, count(DISTINCT p.statue_id) AS statues FROM parts p "
                      "JOIN statues s USING (statue_id) GROUP BY s.period ORDER BY s.period")
    assert text.split() == ["period,statues", "archaic,1", "classical,2"]
    text = _catalogue(out, "summary")
    assert "3 statue(s) in the catalogue" in text and "statues lacking a part:" in text
    lines = {ln.split()[0]: ln.split()[1:] for ln in text.splitlines() if ln.strip()}
    assert lines["left_leg"][1] == "3"  # instances, statues, points: in all three statues
    bad = CliRunner().invoke(cli, ["catalogue", str(out), "query", "SELECT nope FROM parts"])
    assert bad.exit_code == 2 and bad.output.startswith("error: ") and "SQL error" in bad.output


def test_retry_failed_reruns_only_the_failed(run):
    out, before = run["out"], pd.read_parquet(run["out"] / "batch.parquet").set_index("statue_id")
    stamps = {sid: mtimes(out / "statues" / sid) for sid in ("statue_0", "statue_1", "statue_2")}
    args = batch_args(run["manifest"], out, run["conf"], "--retry-failed", "--no-dashboard")
    r = heritage3d_cli(*[1 if a == 2 else a for a in args])  # one worker is enough for one statue
    text = r.communicate(timeout=300)[0]
    assert r.returncode == 0, text[-3000:]
    after = pd.read_parquet(out / "batch.parquet").set_index("statue_id")
    assert after.loc["broken", "attempts"] == before.loc["broken", "attempts"] + 1
    assert after.loc["broken", "status"] == "failed"
    for sid, s in stamps.items():
        assert mtimes(out / "statues" / sid) == s
        assert after.loc[sid, "attempts"] == before.loc[sid, "attempts"]
