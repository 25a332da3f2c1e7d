"""Bad input to ``heritage3d batch`` / ``catalogue``: one line, exit 2, nothing run."""
from __future__ import annotations

import socket
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from heritage3d.batch import BatchConfig
from heritage3d.batch.cluster import plan_cluster
from heritage3d.batch.manifest import read_collection
from heritage3d.cli import main as cli
from heritage3d.core.errors import InputError


def _photos(folder: Path, n: int = 3) -> Path:
    folder.mkdir(parents=True)
    for i in range(n):
        cv2.imwrite(str(folder / f"p{i}.jpg"), np.full((16, 16, 3), 40 * i, np.uint8))
    return folder


def _one_line_error(args: list) -> str:
    r = CliRunner().invoke(cli, [str(a) for a in args])
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    return lines[0]


@pytest.fixture
def folder_collection(tmp_path) -> Path:
    col = tmp_path / "collection"
    for sid in ("apollo", "kore"):
        _photos(col / sid)
        (col / sid / "annotations.json").write_text("{}")
    return col


def test_folder_collection(folder_collection, tmp_path):
    statues = read_collection(folder_collection)
    assert [s.statue_id for s in statues] == ["apollo", "kore"]
    assert statues[0].images == folder_collection / "apollo"
    assert statues[0].annotations == folder_collection / "apollo" / "annotations.json"


def test_manifest_paths_are_relative_to_it_and_metadata_kept(tmp_path):
    _photos(tmp_path / "a")
    pd.DataFrame([{"statue_id": "A1", "images": "a", "period": "roman", "height_m": 1.5}]).to_parquet(
        tmp_path / "m.parquet")
    (st,) = read_collection(tmp_path / "m.parquet")
    assert st.images == tmp_path / "a" and st.metadata == {"period": "roman", "height_m": 1.5}
    assert st.model is None and st.video is None


def test_manifest_missing_column(tmp_path):
    m = tmp_path / "m.csv"
    pd.DataFrame([{"statue_id": "a", "photos": "x"}]).to_csv(m, index=False)
    line = _one_line_error(["batch", m, "-o", tmp_path / "out"])
    assert str(m) in line and "lacks the column(s) images" in line
    assert not (tmp_path / "out").exists()


def test_manifest_duplicate_statue_id(tmp_path):
    m = tmp_path / "m.csv"
    pd.DataFrame([{"statue_id": s, "images": "x"} for s in ("a", "b", "a")]).to_csv(m, index=False)
    line = _one_line_error(["batch", m, "-o", tmp_path / "out"])
    assert line == f"error: {m}: duplicate statue_id a"


def test_statue_id_must_be_a_folder_name(tmp_path):
    m = tmp_path / "m.csv"
    pd.DataFrame([{"statue_id": "../up", "images": "x"}]).to_csv(m, index=False)
    assert "not usable as a folder name" in _one_line_error(["batch", m, "-o", tmp_path / "out"])


def test_scheduler_that_does_not_answer(folder_collection, tmp_path, monkeypatch):
    """The client waits --scheduler-timeout for the scheduler, then gives up in one line."""
    import distributed

    with socket.socket() as s:  # a free port: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    addr = f"tcp://127.0.0.1:{port}"
    timeouts, client = [], distributed.Client

    def spy(*args, **kwargs):
        timeouts.append(kwargs.get("timeout"))
        return client(*args, **kwargs)

    monkeypatch.setattr(distributed, "Client", spy)
    line = _one_line_error(["batch", folder_collection, "-o", tmp_path / "out", "--scheduler", addr,
                            "--scheduler-timeout", "2"])
    assert line == f"error: --scheduler {addr}: no Dask scheduler answered within 2 s"
    assert timeouts == [2.0]


def test_output_of_another_collection(folder_collection, tmp_path):
    other = tmp_path / "other"
    _photos(other / "x")
    out = tmp_path / "out"
    (out / "catalogue" / "statues").mkdir(parents=True)
    (out / "batch.json").write_text(f'{{"collection": "{other.resolve()}"}}')
    line = _one_line_error(["batch", folder_collection, "-o", out])
    assert line == f"error: {out}: holds the catalogue of another collection ({other.resolve()}); use another -o"
    (out / "batch.json").unlink()  # a catalogue nobody claimed is refused too
    assert "without batch.json" in _one_line_error(["batch", folder_collection, "-o", out])


def test_catalogue_errors(tmp_path):
    assert "no catalogue" in _one_line_error(["catalogue", tmp_path, "summary"])


def test_conf_checks():
    with pytest.raises(InputError, match="unknown option"):
        BatchConfig.from_dict({"wokers": 2})
    with pytest.raises(InputError, match="batch: workers must be at least 1"):
        BatchConfig.from_dict({"workers": 0})
    with pytest.raises(InputError, match="unknown pipeline stage"):
        BatchConfig.from_dict({"pipeline": {"reconstrut": {}}})


def test_cluster_sized_to_cores_and_memory():
    gb = 2**30
    # 16 cores, 64 GB, 2 GB a statue: 16 one-thread workers; 8 GB a statue: 8 workers x 2 threads
    assert plan_cluster(BatchConfig.from_dict({}), cores=16, memory=64 * gb) == \
        {"workers": 16, "threads": 1, "memory_limit": 4 * gb}
    assert plan_cluster(BatchConfig.from_dict({"statue_memory": "8GiB"}), cores=16, memory=64 * gb) == \
        {"workers": 8, "threads": 2, "memory_limit": 8 * gb}
    assert plan_cluster(BatchConfig.from_dict({"statue_memory": "8GiB"}), cores=2, memory=4 * gb)["workers"] == 1
    assert plan_cluster(BatchConfig.from_dict({"workers": 3, "memory_limit": "1GB"}), cores=12, memory=64 * gb) == \
        {"workers": 3, "threads": 4, "memory_limit": 10**9}


def test_a_rerun_with_other_options_is_refused_naming_them(folder_collection, tmp_path):
    """OUT/batch.json records the options that decide the statues' outputs: the same
    ones pass (and the cluster's size is no change), others are refused before any
    cluster starts, --overwrite clears what was made and passes."""
    from heritage3d.batch.records import start
    from heritage3d.core.errors import ChangedOptions

    out = tmp_path / "out"
    out.mkdir()
    cfg = BatchConfig.from_dict({"formats": ["ply"], "pipeline": {"fuse": {"meshes": False}}})
    start(out, folder_collection, cfg, None, overwrite=False)
    start(out, folder_collection, BatchConfig.from_dict({**cfg.to_dict(), "workers": 3}), None, overwrite=False)
    (out / "catalogue" / "statues").mkdir(parents=True)
    (out / "catalogue" / "statues" / "apollo.parquet").write_text("made with ply")
    line = _one_line_error(["batch", folder_collection, "-o", out, "--format", "las",
                            "--config", _yaml(tmp_path, "pipeline: {fuse: {meshes: false}}")])
    assert "formats (['ply'] -> ['las'])" in line and "--overwrite" in line
    changed = BatchConfig.from_dict({**cfg.to_dict(), "pipeline": {"fuse": {"part_share": 0.4}}})
    with pytest.raises(ChangedOptions, match=r"pipeline\.fuse\.part_share \(0\.3 -> 0\.4\)"):
        start(out, folder_collection, changed, None, overwrite=False)
    start(out, folder_collection, changed, None, overwrite=True)
    assert not (out / "catalogue").exists()
    start(out, folder_collection, changed, None, overwrite=False)  # recorded: the same now


def _yaml(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "batch.yaml"
    path.write_text(text + "\n")
    return path
