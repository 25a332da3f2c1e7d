"""``heritage3d texture`` reruns: the same options and model keep the mesh, another
option is refused in one line naming it, ``--overwrite`` redoes it."""
from __future__ import annotations

import shutil

import pytest

from heritage3d.core.errors import ChangedOptions
from heritage3d.core.io import read_json, write_json
from heritage3d.texture import main

CONF = {"budget": 1000, "texture_size": 128, "views_per_face": 2}


def test_texture_rerun_keeps_refuses_or_redoes(sphere_ws, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(sphere_ws.root, ws)
    shutil.rmtree(ws / "exports", ignore_errors=True)
    (ws / "report" / "texture.json").unlink(missing_ok=True)
    glb = main(CONF, ws)
    stamp = glb.stat().st_mtime_ns
    assert read_json(ws / "report" / "texture.json")["complete"] is True
    assert main(CONF, ws) == glb and glb.stat().st_mtime_ns == stamp  # the same: nothing recomputed
    with pytest.raises(ChangedOptions) as e:
        main({**CONF, "views_per_face": 3}, ws)
    assert "views_per_face (2 -> 3)" in str(e.value) and "--overwrite" in str(e.value) and "\n" not in str(e.value)
    assert glb.stat().st_mtime_ns == stamp
    main({**CONF, "views_per_face": 3}, ws, overwrite=True)
    assert glb.stat().st_mtime_ns != stamp
    assert read_json(ws / "report" / "texture.json")["config"]["views_per_face"] == 3


def test_a_killed_texture_is_redone_not_refused(sphere_ws, tmp_path):
    """The record says ``complete: false`` until the mesh is written: a rerun redoes it."""
    ws = tmp_path / "ws"
    shutil.copytree(sphere_ws.root, ws)
    glb = main(CONF, ws, overwrite=True)
    record = ws / "report" / "texture.json"
    data = read_json(record)
    data["complete"] = False  # what a kill between the two saves leaves
    write_json(record, data)
    stamp = glb.stat().st_mtime_ns
    assert main(CONF, ws) == glb and glb.stat().st_mtime_ns != stamp
    assert read_json(record)["complete"] is True


def test_deleted_texture_files_are_made_again(sphere_ws, tmp_path):
    """The record lives in WS/report: with textured.glb (or its atlas) deleted by hand, the
    same command makes the files again instead of reporting them up to date."""
    ws = tmp_path / "ws"
    shutil.copytree(sphere_ws.root, ws)
    glb = main(CONF, ws, overwrite=True)
    for name in ("textured.glb", "textured.png"):
        (ws / "exports" / name).unlink()
        assert main(CONF, ws) == glb and (ws / "exports" / name).exists()
