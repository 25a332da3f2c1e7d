"""An export interrupted after its first format (as by a kill) is resumed by a rerun with
the same options, not refused for files "no export.json explains"."""
from __future__ import annotations

import shutil

import pytest

from heritage3d import export


def test_export_interrupted_after_a_format_resumes(vote_ws, tmp_path, monkeypatch):
    ws = tmp_path / "ws"
    shutil.copytree(vote_ws, ws)
    shutil.rmtree(ws / "exports", ignore_errors=True)

    def killed(*a, **k):
        raise SystemExit(-9)  # dies here: points.ply is written, export.json lists no file yet

    with monkeypatch.context() as m:
        m.setattr(export, "write_las", killed)
        with pytest.raises(SystemExit):
            export.main(None, ws, formats=["ply", "las"])
    assert (ws / "exports" / "points.ply").exists() and not (ws / "exports" / "points.las").exists()
    files = export.main(None, ws, formats=["ply", "las"])
    assert sorted(p.name for p in files) == ["points.las", "points.ply"]
    ref = tmp_path / "ref"
    shutil.copytree(vote_ws, ref)
    shutil.rmtree(ref / "exports", ignore_errors=True)
    export.main(None, ref, formats=["ply", "las"])
    for name in ("points.ply", "points.las"):
        assert (ws / "exports" / name).read_bytes() == (ref / "exports" / name).read_bytes()
